//! Behaviour of the segment against hand-computed cases.

use crate::observation::{Leader, OBS_DIM};
use crate::segment::{End, Segment};
use crate::{Dist, Envelope, Idm, Layout, SafetyConfig, SegmentConfig};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn config(vehicles: usize) -> SegmentConfig {
    let mut c = SegmentConfig::paper(vehicles);
    // Most cases here were computed for the paper's zones (they include the leaders, widths follow v).
    c.observation.layout = Layout::PaperFloor;
    c.traffic.initial_speed = Dist::fixed(30.0);
    c.traffic.entry_headway_s = Dist::fixed(2.0);
    c.motivation.desired_speed_factor = Dist::fixed(1.0);
    c.motivation.risk_threshold = Dist::fixed(1.5);
    c
}

fn close(a: f32, b: f32, tol: f32) -> bool {
    (a - b).abs() <= tol
}

#[test]
fn zone_widths_and_averages() {
    let mut seg = Segment::new(config(5), 1).unwrap();
    // Ego (slot 4) at x = 100 m, 20 m/s: zones are max(20 × 1.5, 10) = 30 m wide, from its front.
    // Rears: slot 3 at 110 (zone 1), slots 2 and 1 at 135 and 137 (zone 2), slot 0 at 295 (beyond zone 4).
    seg.test_place(&[(0, 300.0, 10.0), (1, 142.0, 26.0), (2, 140.0, 22.0), (3, 115.0, 18.0), (4, 100.0, 20.0)]);
    let d = seg.driver_state(4);
    assert_eq!(d.zone_speeds, [Some(18.0), Some(24.0), None, None]);
    assert_eq!(d.leaders[0], Some(Leader { gap: 10.0, speed: 18.0 }));
    assert_eq!(d.leaders[1], Some(Leader { gap: 20.0, speed: 22.0 }));
    let o = seg.observations()[4];
    let lim = seg.config().road.speed_limit;
    assert!(close(o[1], 18.0 / lim, 1e-6) && close(o[2], 24.0 / lim, 1e-6) && o[3] == 1.0 && o[4] == 1.0);
    // A slow ego gets the minimum width of 10 m: slot 3's rear 10 m ahead falls in zone 2.
    seg.test_place(&[(3, 115.0, 18.0), (4, 100.0, 2.0)]);
    assert_eq!(seg.driver_state(4).zone_speeds, [None, Some(18.0), None, None]);
    // A vehicle whose rear lies exactly on a zone boundary belongs to the farther zone.
    seg.test_place(&[(3, 135.0, 18.0), (4, 100.0, 20.0)]);
    assert_eq!(seg.driver_state(4).zone_speeds, [None, Some(18.0), None, None]);
}

#[test]
fn entry_needs_the_headway_gap_and_low_risk() {
    let mut seg = Segment::new(config(2), 1).unwrap();
    assert_eq!(seg.active(), &[0]);
    // Slot 0 drives at 30 m/s; slot 1 (v_init 30, h_entry 2) needs a gap of 60 m behind its rear,
    // i.e. slot 0's front at ≥ 65 m: after 4 decisions it is at 60 m, after 5 at 75 m.
    for k in 1..=5 {
        seg.step(&[0.0, 0.0]).unwrap();
        assert_eq!(seg.is_active(1), k == 5, "after decision {k}");
    }
    // Same gap, but the leader is slow: ER = 30/65 + 4 × 20/65 ≈ 1.69 ≥ 1 blocks the entry.
    let mut seg = Segment::new(config(2), 1).unwrap();
    seg.test_place(&[(0, 65.0, 10.0)]);
    seg.queue_next = 1;
    seg.step(&[0.0, 0.0]).unwrap(); // 10 m/s × 0.5 s: front at 70, gap 65
    assert!(!seg.is_active(1));
}

#[test]
fn collision_terminates_the_rear_and_truncates_the_front() {
    let mut seg = Segment::new(config(3), 1).unwrap();
    // Slot 0 stands at 50 m; slot 1 comes at 30 m/s with a 5 m gap; slot 2 far behind.
    seg.test_place(&[(0, 50.0, 0.0), (1, 40.0, 30.0), (2, 0.0, 5.0)]);
    let info = seg.step(&[0.0, 0.0, 0.0]).unwrap();
    let o = seg.outcomes();
    // −(10 + 0.2 × 30): the closing speed at impact is 30 m/s.
    assert_eq!(o[1].end, End::Terminated);
    assert!(close(o[1].reward, -16.0, 1e-4), "{}", o[1].reward);
    assert_eq!(o[0].end, End::Truncated);
    assert!(o[0].acted && o[1].acted && o[2].acted);
    assert_eq!(o[2].end, End::Continue);
    assert_eq!(seg.active(), &[2]);
    assert!(!info.episode_ended);
    // Run the episode out: it ends once slot 2 exits, with one collision and slot 1 scored.
    let mut ended = None;
    for _ in 0..1000 {
        if seg.step(&[0.0, 0.0, 1.0]).unwrap().episode_ended {
            ended = seg.last_episode().cloned();
            break;
        }
    }
    let m = ended.expect("the episode ends when every vehicle is gone");
    assert_eq!(m.segment.collisions, 1);
    assert_eq!((m.agents[0].collisions, m.agents[1].collisions, m.agents[2].collisions), (1, 1, 0));
    assert!(m.agents[2].exited && !m.agents[1].exited);
    assert!(close(m.agents[1].score, -16.0, 1e-4), "one decision, the collision penalty");
    assert_eq!(seg.episode(), 1);
    assert_eq!(seg.active(), &[0], "the next episode starts with its first vehicle");
}

#[test]
fn exit_and_time_limit_are_truncations() {
    let mut seg = Segment::new(config(2), 1).unwrap();
    seg.test_place(&[(0, 1999.0, 30.0), (1, 500.0, 30.0)]);
    let info = seg.step(&[0.0, 0.0]).unwrap();
    assert_eq!(seg.outcomes()[0].end, End::Truncated);
    assert!(close(seg.outcomes()[0].reward, (30.0f32 / 36.11).powi(2), 1e-4), "no leader: velocity term only");
    assert_eq!(seg.outcomes()[1].end, End::Continue);
    assert!(!info.episode_ended);

    let mut c = config(2);
    c.episode.max_decisions = 3;
    let mut seg = Segment::new(c, 1).unwrap();
    for k in 1..=3 {
        let info = seg.step(&[0.0, 0.0]).unwrap();
        assert_eq!(info.episode_ended, k == 3);
        let want = if k == 3 { End::Truncated } else { End::Continue };
        assert_eq!(seg.outcomes()[0].end, want);
    }
    let m = seg.last_episode().unwrap();
    assert_eq!(m.segment.decisions, 3);
    assert_eq!(m.agents[0].score, -1.0, "still on the road at the end");
    assert_eq!(m.agents[1].score, -1.0, "never entered");
}

#[test]
fn standstill_and_blocked_entry_end_the_episode() {
    let mut seg = Segment::new(config(2), 1).unwrap();
    let mut ended_at = None;
    for k in 1..=200 {
        if seg.step(&[-1.0, -1.0]).unwrap().episode_ended {
            ended_at = Some(k);
            break;
        }
    }
    // Slot 0 stops within 6 s; slot 1 can never enter: the blocked-entry rule (60 s = 120 decisions)
    // ends the episode; the standstill rule (20 s) would too once slot 0 stands.
    let k = ended_at.expect("a blocked road must end");
    assert!(k <= 120, "ended after {k} decisions");
    let m = seg.last_episode().unwrap();
    assert!(!m.agents[1].entered);
}

#[test]
fn nan_actions_are_refused_and_out_of_range_actions_clamped() {
    let mut seg = Segment::new(config(2), 1).unwrap();
    let before = seg.clone().vehicles().collect::<Vec<_>>();
    match seg.step(&[f32::NAN, 0.0]) {
        Err(crate::Error::NanAction { vehicle }) => assert_eq!(vehicle, 0),
        other => panic!("{other:?}"),
    }
    assert_eq!(seg.vehicles().collect::<Vec<_>>(), before, "nothing moved");
    // Slot 1 is queued, so its NaN is ignored.
    seg.step(&[0.0, f32::NAN]).unwrap();
    assert!(matches!(seg.step(&[0.0]), Err(crate::Error::ActionCount { expected: 2, got: 1 })));
    seg.step(&[7.0, 0.0]).unwrap();
    let v = seg.vehicles().next().unwrap();
    assert_eq!(v.acceleration, 5.0);
    seg.step(&[f32::NEG_INFINITY, 0.0]).unwrap();
    assert_eq!(seg.vehicles().next().unwrap().acceleration, -5.0);
    assert_eq!(seg.agents[0].clamped, 2);
    assert_eq!(seg.totals.clamped, 2);
}

#[test]
fn kinematics_by_hand_and_never_reversing() {
    let mut seg = Segment::new(config(1), 1).unwrap();
    seg.test_place(&[(0, 100.0, 10.0)]);
    seg.step(&[0.4]).unwrap(); // 2 m/s² for 0.5 s: x += 10 × 0.5 + ½ × 2 × 0.25
    let v = seg.vehicles().next().unwrap();
    assert!(close(v.x, 105.25, 1e-3) && close(v.speed, 11.0, 1e-4), "{v:?}");
    seg.test_place(&[(0, 100.0, 1.0)]);
    seg.step(&[-1.0]).unwrap(); // −5 m/s²: stops after 0.2 s and 0.1 m
    let v = seg.vehicles().next().unwrap();
    assert!(close(v.x, 100.1, 1e-4) && v.speed == 0.0, "{v:?}");
    seg.step(&[-1.0]).unwrap();
    assert!(close(seg.vehicles().next().unwrap().x, 100.1, 1e-4));
}

fn trajectory(seed: u64, decisions: usize) -> Vec<(u32, f32, f32)> {
    let mut c = SegmentConfig::paper(12);
    c.road.length_m = 1000.0;
    let mut seg = Segment::new(c, seed).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0xabcdef);
    let mut out = Vec::new();
    let mut actions = vec![0.0; 12];
    for _ in 0..decisions {
        for a in &mut actions {
            *a = rng.random_range(-0.6..0.6);
        }
        seg.step(&actions).unwrap();
        out.extend(seg.vehicles().map(|v| (v.agent, v.x, v.speed)));
    }
    out
}

#[test]
fn same_seed_same_trajectory_other_seed_other_trajectory() {
    assert_eq!(trajectory(5, 300), trajectory(5, 300));
    assert_ne!(trajectory(5, 300), trajectory(6, 300));
}

#[test]
fn random_decisions_stay_finite() {
    let mut c = SegmentConfig::paper(20);
    c.road.length_m = 800.0;
    c.reward = crate::RewardConfig::paper();
    let mut seg = Segment::new(c, 42).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(42);
    let mut actions = vec![0.0f32; 20];
    let (mut decisions, mut episodes, mut terminations) = (0usize, 0, 0);
    while decisions < 100_000 {
        for a in &mut actions {
            *a = rng.random_range(-1.5..1.5);
        }
        let info = seg.step(&actions).unwrap();
        decisions += info.acted;
        episodes += info.episode_ended as usize;
        for o in seg.outcomes().iter().filter(|o| o.acted) {
            assert!(o.reward.is_finite() && (-1.0..=1.0).contains(&o.reward));
            assert!(o.next_observation.iter().all(|x| x.is_finite()), "{:?}", o.next_observation);
            terminations += (o.end == End::Terminated) as usize;
        }
        for &i in seg.active() {
            let obs = seg.observations()[i as usize];
            assert_eq!(obs.len(), OBS_DIM);
            assert!(obs.iter().all(|x| x.is_finite()));
        }
    }
    assert!(episodes > 10, "{episodes} episodes");
    assert!(terminations > 0, "random driving should crash sometimes");
}

#[test]
fn idm_settles_at_its_desired_speed_on_an_empty_road() {
    let mut c = config(1);
    c.road.length_m = 20_000.0;
    c.traffic.initial_speed = Dist::fixed(28.0);
    c.motivation.desired_speed_factor = Dist::fixed(33.0 / 36.11);
    let mut seg = Segment::new(c, 3).unwrap();
    let idm = Idm::default();
    for _ in 0..400 {
        let u = idm.action(seg.driver_state(0), 5.0);
        seg.step(&[u]).unwrap();
    }
    let v = seg.vehicles().next().unwrap();
    assert!(close(v.speed, v.desired_speed, 0.05), "{} vs v0 {}", v.speed, v.desired_speed);
}

#[test]
fn idm_platoon_of_30_finishes_without_collision() {
    let mut seg = Segment::new(SegmentConfig::paper(30), 1).unwrap();
    let idm = Idm::default();
    let mut actions = vec![0.0; 30];
    let m = loop {
        for &i in seg.active() {
            actions[i as usize] = idm.action(seg.driver_state(i as usize), 5.0);
        }
        if seg.step(&actions).unwrap().episode_ended {
            break seg.last_episode().unwrap().clone();
        }
    };
    assert_eq!(m.segment.collisions, 0);
    assert!(m.agents.iter().all(|a| a.exited), "every vehicle exits");
    assert!(m.segment.throughput_per_hour > 0.0 && m.segment.mean_speed > 20.0, "{:?}", m.segment);
    let mean = m.mean_score();
    assert!(mean > 0.5 && mean < 0.95, "IDM scores {mean}: below the bar, above nothing");
}

/// IDM drives every agent of `c` for one episode; returns the episode's metrics and the scripted kinds seen.
fn idm_episode(c: SegmentConfig, seed: u64) -> (crate::EpisodeMetrics, Vec<crate::ScriptKind>) {
    let n = c.traffic.vehicles;
    let mut seg = Segment::new(c, seed).unwrap();
    let idm = Idm::default();
    let mut actions = vec![0.0; n];
    let kinds: Vec<_> = seg.scripted().collect();
    loop {
        for &i in seg.active() {
            actions[i as usize] = idm.action(seg.driver_state(i as usize), 5.0);
        }
        if seg.step(&actions).unwrap().episode_ended {
            return (seg.last_episode().unwrap().clone(), kinds);
        }
    }
}

#[test]
fn idm_drives_the_evented_road_without_collision() {
    let mut seen = std::collections::HashSet::new();
    for seed in 0..400 {
        let (m, kinds) = idm_episode(SegmentConfig::with_vehicles(if seed % 2 == 0 { 10 } else { 30 }), seed);
        assert_eq!((m.segment.collisions, m.segment.scripted_collisions), (0, 0), "seed {seed}: {kinds:?}");
        seen.extend(kinds);
    }
    assert_eq!(seen.len(), 4, "every scripted family happened in 400 episodes: {seen:?}");
}

/// A fingerprint (FNV-1a over the bits) of every position, speed, reward and observation of 2,000
/// decisions of 12 IDM drivers with a deterministic wobble on their actions.
fn fingerprint(c: SegmentConfig, seed: u64) -> u64 {
    let n = c.traffic.vehicles;
    let mut seg = Segment::new(c, seed).unwrap();
    let idm = Idm::default();
    let mut actions = vec![0.0; n];
    let mut h: u64 = 0xcbf29ce484222325;
    let mut mix = |x: u32| {
        h ^= x as u64;
        h = h.wrapping_mul(0x100000001b3);
    };
    for k in 0..2000u32 {
        for &i in seg.active() {
            let wobble = ((k * 7 + i * 13) % 11) as f32 * 0.02 - 0.1;
            actions[i as usize] = (idm.action(seg.driver_state(i as usize), 5.0) + wobble).clamp(-1.0, 1.0);
        }
        seg.step(&actions).unwrap();
        for v in seg.vehicles() {
            mix(v.agent);
            mix(v.x.to_bits());
            mix(v.speed.to_bits());
        }
        for o in seg.outcomes().iter().filter(|o| o.acted) {
            mix(o.reward.to_bits());
            o.next_observation.iter().for_each(|f| mix(f.to_bits()));
        }
    }
    h
}

#[test]
fn the_paper_road_is_unchanged() {
    // Fingerprints of the plain road as it was before training events existed (commit 19ea00a's
    // `SegmentConfig::with_vehicles(12)`, the same driving), computed with that code.
    // Observation layout 2 (the `paper` profile's; 1 differs only below 1 m/s).
    let mut c = SegmentConfig::paper(12);
    c.reward = crate::RewardConfig::paper();
    c.observation.layout = Layout::PaperFloor;
    assert_eq!(fingerprint(c.clone(), 7), 0x39cf111047abfc45);
    assert_eq!(fingerprint(c, 8), 0x72cdc90882d01660);
    // With events on, the same seed gives other traffic.
    assert_ne!(fingerprint(SegmentConfig::with_vehicles(12), 7), 0x39cf111047abfc45);
}

/// Only `family` on, always.
fn only(family: &str) -> SegmentConfig {
    let mut c = SegmentConfig::paper(10);
    let e = &mut c.traffic.events;
    match family {
        "hard_braking" => e.hard_braking.probability = 1.0,
        "stopped_vehicle" => e.stopped_vehicle.probability = 1.0,
        "slow_vehicle" => e.slow_vehicle.probability = 1.0,
        "stop_and_go" => e.stop_and_go.probability = 1.0,
        "dense_entry" => e.dense_entry.probability = 1.0,
        other => panic!("{other}"),
    }
    c
}

/// Every vehicle view of one IDM-driven episode, per decision.
fn views(c: SegmentConfig, seed: u64) -> Vec<Vec<crate::VehicleView>> {
    let n = c.traffic.vehicles;
    let mut seg = Segment::new(c, seed).unwrap();
    let idm = Idm::default();
    let mut actions = vec![0.0; n];
    let mut out = vec![seg.vehicles().collect::<Vec<_>>()];
    for _ in 0..1200 {
        for &i in seg.active() {
            assert!((i as usize) < n, "only agents act");
            actions[i as usize] = idm.action(seg.driver_state(i as usize), 5.0);
        }
        if seg.step(&actions).unwrap().episode_ended {
            break;
        }
        out.push(seg.vehicles().collect());
    }
    out
}

fn of_kind(views: &[Vec<crate::VehicleView>], kind: crate::ScriptKind) -> Vec<crate::VehicleView> {
    views.iter().flatten().filter(|v| v.scripted == Some(kind)).copied().collect()
}

#[test]
fn every_event_family_happens_deterministically() {
    use crate::ScriptKind as K;
    for family in ["hard_braking", "stopped_vehicle", "slow_vehicle", "stop_and_go", "dense_entry"] {
        assert_eq!(views(only(family), 3), views(only(family), 3), "{family}: same seed, same traffic");
        assert_ne!(views(only(family), 3), views(only(family), 4), "{family}: other seed, other traffic");
    }
    // Hard braking: decelerations of at least 2 m/s² (drawn in [2, 5]) while no vehicle is close ahead.
    let v = views(only("hard_braking"), 3);
    let brakers = of_kind(&v, K::HardBraking);
    assert!(!brakers.is_empty());
    assert!(brakers.iter().any(|b| b.acceleration <= -2.0), "it brakes hard");
    assert!(brakers.iter().any(|b| b.acceleration > 0.0), "and resumes");
    // A stopped vehicle stands on the lane, then drives off.
    let v = views(only("stopped_vehicle"), 3);
    let stopped = of_kind(&v, K::Stopped);
    assert!(stopped.iter().filter(|s| s.speed == 0.0).count() >= 10, "stands for at least 5 s");
    assert!(stopped.iter().any(|s| s.speed > 5.0), "then drives off");
    let x0 = stopped[0].x;
    assert!((300.0..=1800.0).contains(&x0), "at its drawn position {x0}");
    // It appears only where the vehicle behind it can still stop at 4 m/s² after one decision.
    for seed in 0..30 {
        let v = views(only("stopped_vehicle"), seed);
        let Some(frame) = v.iter().find(|d| d.iter().any(|w| w.scripted == Some(K::Stopped))) else { continue };
        let k = frame.iter().position(|w| w.scripted == Some(K::Stopped)).unwrap();
        if let Some(b) = frame.get(k + 1) {
            let need = b.speed * 0.5 + b.speed * b.speed / 8.0 + 5.0;
            assert!(frame[k].x - 5.0 - b.x >= need - 1.0, "seed {seed}: gap {} < {need}", frame[k].x - 5.0 - b.x);
        }
    }
    // A slow vehicle keeps to 15–25 m/s.
    let v = views(only("slow_vehicle"), 3);
    let slow = of_kind(&v, K::Slow);
    assert!(!slow.is_empty() && slow.iter().all(|s| s.speed >= 14.5 && s.speed <= 25.5));
    // Stop and go: low speeds (≤ 8 m/s) and high speeds (≥ 20 m/s).
    let v = views(only("stop_and_go"), 3);
    let wave = of_kind(&v, K::StopAndGo);
    assert!(wave.iter().any(|s| s.speed <= 8.5) && wave.iter().any(|s| s.speed >= 19.5));
    // Dense entry: agents enter below the paper's 28 m/s, at headways the paper's entry refuses.
    let seg = Segment::new(only("dense_entry"), 3).unwrap();
    assert!(seg.dense_entry());
    let v: Vec<_> = (3..8).flat_map(|seed| views(only("dense_entry"), seed)).collect();
    let entries: Vec<_> = v.iter().flatten().filter(|w| w.x < 1e-6).collect();
    assert!(entries.iter().any(|w| w.speed < 28.0), "slow entries");
    let thw: Vec<f32> = v
        .iter()
        .flat_map(|d| d.windows(2).filter(|p| p[1].x < 1e-6).map(|p| (p[0].x - 5.0 - p[1].x) / p[1].speed.max(0.1)))
        .collect();
    assert!(thw.iter().any(|&t| t < 1.4), "short headways at entry: {thw:?}");
    // The paper road has no scripted vehicle.
    let v = views(SegmentConfig::paper(10), 3);
    assert!(v.iter().flatten().all(|w| w.scripted.is_none()));
}

#[test]
fn monotone_layout_zones_leave_the_leaders_out() {
    let mut c = config(5);
    c.observation.layout = Layout::Monotone;
    let mut seg = Segment::new(c, 1).unwrap();
    // Ego (slot 4) at 100 m; leaders' rears at 110 and 135; slot 1's rear at 137 − 100 = 37 m ahead,
    // slot 0's at 295 − 100 = 195 m. Zones are 36.11 × 1.5 = 54.2 m wide whatever the ego's speed.
    seg.test_place(&[(0, 300.0, 10.0), (1, 142.0, 26.0), (2, 140.0, 22.0), (3, 115.0, 18.0), (4, 100.0, 20.0)]);
    let d = *seg.driver_state(4);
    let w = 36.11f32 * 1.5;
    // Slot 1 at p = 37/w − 0.5 into zone 1 and 2; slot 0 at p = 195/w − 0.5 into zones 4 (and beyond).
    let p1 = 37.0 / w - 0.5;
    let p0 = 195.0 / w - 0.5 - 3.0;
    let lim = 36.11;
    let blend = |wt: f32, v: f32| wt * v + (1.0 - wt) * lim;
    let want = [blend(1.0 - p1, 26.0), blend(p1, 26.0), lim, blend(1.0 - p0, 10.0)];
    for k in 0..4 {
        assert!(close(d.zone_speeds[k].unwrap_or(lim), want[k], 1e-3), "zone {k}: {:?} vs {want:?}", d.zone_speeds);
    }
    assert_eq!(d.zone_speeds[2], None);
    assert_eq!(d.leaders[0], Some(Leader { gap: 10.0, speed: 18.0 }));
    // The same scene seen by a slow ego: the same zones.
    seg.test_place(&[(0, 300.0, 10.0), (1, 142.0, 26.0), (2, 140.0, 22.0), (3, 115.0, 18.0), (4, 100.0, 2.0)]);
    assert_eq!(seg.driver_state(4).zone_speeds, d.zone_speeds);
    assert_eq!(seg.observations()[4], Layout::Monotone.observe(seg.driver_state(4)));
}

/// The envelope's promise (crate::safety): from a safe state, a follower that asks for +5 m/s² at every
/// decision and gets `min(that, a_safe)` never hits a leader that brakes at up to B, and the envelope never
/// asks it to brake harder than it can.
#[test]
fn the_envelope_keeps_a_greedy_follower_off_any_leader_that_brakes_within_b() {
    for leader_braking in [5.0f32, 3.0] {
        let mut c = config(2);
        c.road.length_m = 1e6;
        c.episode.max_decisions = 100_000;
        c.episode.standstill_limit_s = 1e6;
        let safety =
            SafetyConfig { envelope: true, leader_deceleration_mps2: Some(leader_braking), ..Default::default() };
        let env = safety.envelope_on(&c.road).unwrap();
        let b = c.road.max_acceleration;
        let mut rng = ChaCha8Rng::seed_from_u64(leader_braking as u64);
        let mut runs = 0;
        while runs < 300 {
            let (vf, vl, gap) =
                (rng.random_range(0.0..45.0f32), rng.random_range(0.0..45.0f32), rng.random_range(0.0..150.0f32));
            let mut seg = Segment::new(c.clone(), runs).unwrap();
            seg.test_place(&[(0, 200.0, vl), (1, 200.0 - 5.0 - gap, vf)]);
            if env.safe_acceleration(seg.driver_state(1)).unwrap() < -b {
                continue; // not a safe state to start from
            }
            runs += 1;
            // The leader: full braking, random pedal or flooring it, in spells.
            let mut mode = 0;
            for step in 0..150 {
                if step % 8 == 0 {
                    mode = rng.random_range(0..3);
                }
                let lead = match mode {
                    0 => -leader_braking / b,
                    1 => rng.random_range(-leader_braking / b..=1.0),
                    _ => 1.0,
                };
                let state = *seg.driver_state(1);
                // Riding the boundary, positions of a few km carry f32 rounding of ~0.1 mm, which at a
                // creeping speed is a large deceleration: judge feasibility with 5 mm of slack.
                let slack = Envelope { margin_m: env.margin_m - 0.005, ..env };
                let a_safe = slack.safe_acceleration(&state).unwrap();
                assert!(a_safe >= -b - 1e-3, "asked to brake at {a_safe} from {state:?} (B {leader_braking})");
                let (u, _) = env.cap(&state, 1.0);
                seg.step(&[lead, u]).unwrap();
                let o = seg.outcomes()[1];
                assert_ne!(o.end, End::Terminated, "collision from {state:?} (B {leader_braking}, step {step})");
                assert!(seg.is_active(1));
            }
        }
    }
}
