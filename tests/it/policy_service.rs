//! The Policy service in-process, on a policy trained by a short seeded run in the test.

use genepi_policy::PolicySet;
use genepi_policy::service::{MAX_DRIVERS_PER_REQUEST, PolicyService, driver_state_to_proto, serve};
use genepi_proto::pb;
use genepi_proto::pb::policy_client::PolicyClient;
use genepi_run::config::Config;
use genepi_run::lockstep;
use genepi_sim::{Segment, SegmentConfig};
use std::sync::OnceLock;
use tonic::Code;
use tonic::transport::Channel;

/// A policy trained for 1,200 lockstep steps (6 agents, 1 km road: enough car following to learn to
/// brake), shared by the tests of this file.
fn trained() -> &'static PolicySet {
    static SET: OnceLock<PolicySet> = OnceLock::new();
    SET.get_or_init(|| {
        let mut cfg = Config::default();
        cfg.run.agents = 6;
        cfg.run.seed = 8;
        cfg.road.length_m = 1000.0;
        lockstep(&cfg, 1200).unwrap()
    })
}

async fn start(set: PolicySet) -> (PolicyClient<Channel>, tokio::sync::oneshot::Sender<()>, String) {
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = format!("http://{}", listener.local_addr().unwrap());
    let (tx, rx) = tokio::sync::oneshot::channel::<()>();
    tokio::spawn(async move {
        serve(PolicyService::fixed(set), &Default::default(), listener, async {
            let _ = rx.await;
        })
        .await
    });
    let c = crate::common::retry("connecting to the policy service", 100, || {
        let addr = addr.clone();
        async move { PolicyClient::connect(addr).await.ok() }
    })
    .await;
    (c, tx, addr)
}

fn driver(speed: f32, desired: f32, leaders: Vec<pb::Leader>) -> pb::DriverState {
    pb::DriverState {
        speed,
        desired_speed: desired,
        risk_threshold: 1.5,
        zone_speeds: vec![],
        leaders,
        speed_limit: None,
    }
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn drivers_accelerate_on_a_free_road_and_brake_behind_a_slow_leader() {
    let (mut c, stop, _) = start(trained().clone()).await;
    let free = driver(25.0, 36.0, vec![]);
    // Closing at 8 m/s on a leader 25 m ahead: ER = 1.2 + 4 × 0.32 = 2.5, well above δ = 1.5.
    let closing = driver(30.0, 36.0, vec![pb::Leader { gap: 25.0, speed: 22.0 }]);
    let far = driver(30.0, 36.0, vec![pb::Leader { gap: 40.0, speed: 20.0 }]);
    let r = c.act(pb::ActRequest { drivers: vec![free, closing, far] }).await.unwrap().into_inner();
    assert_eq!(r.acceleration.len(), 3);
    assert!(r.acceleration[0] > 0.5, "below its desired speed on a free road it accelerates: {:?}", r.acceleration);
    assert!(r.acceleration[1] < -1.0, "closing fast on a slow leader at a short gap it brakes: {:?}", r.acceleration);
    assert!(r.acceleration[2] < 0.0, "closing on a slow leader it does not speed up: {:?}", r.acceleration);
    assert!(r.acceleration.iter().all(|a| a.abs() <= 5.0));
    assert_eq!(r.policy_version, trained().version);
    let _ = stop.send(());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn act_matches_the_evaluators_noise_free_action_for_simulator_states() {
    let set = trained().clone();
    let (mut c, stop, _) = start(set.clone()).await;
    let mut seg = Segment::new(SegmentConfig::with_vehicles(10), 99).unwrap();
    let mut actions = vec![0.0f32; 10];
    let mut checked = 0;
    for step in 0..120 {
        let active: Vec<u32> = seg.active().to_vec();
        let obs: Vec<f32> = active.iter().flat_map(|&i| seg.observations()[i as usize]).collect();
        let mut u = vec![0.0; active.len()];
        set.act(&obs, &vec![0; active.len()], &mut u).unwrap();
        // The actor's noise-free action: the simulator's observation, then the envelope on its state.
        let envelope = set.envelope().expect("the default profile drives with the envelope");
        for (u, &i) in u.iter_mut().zip(&active) {
            *u = envelope.cap(seg.driver_state(i as usize), *u).0;
        }
        if step % 10 == 0 {
            let drivers = active.iter().map(|&i| driver_state_to_proto(seg.driver_state(i as usize))).collect();
            let r = c.act(pb::ActRequest { drivers }).await.unwrap().into_inner();
            let want: Vec<f32> = u.iter().map(|u| u * 5.0).collect();
            assert_eq!(r.acceleration, want, "step {step}");
            checked += active.len();
        }
        for (k, &i) in active.iter().enumerate() {
            actions[i as usize] = u[k];
        }
        seg.step(&actions).unwrap();
    }
    assert!(checked > 30, "{checked} drivers compared");
    let _ = stop.send(());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn bad_drivers_are_refused_with_their_index_and_field() {
    let (mut c, stop, _) = start(trained().clone()).await;
    let ok = driver(30.0, 36.0, vec![pb::Leader { gap: 40.0, speed: 30.0 }]);
    let cases: Vec<(pb::DriverState, &str)> = vec![
        (pb::DriverState { speed: f32::NAN, ..ok.clone() }, "drivers[1].speed"),
        (pb::DriverState { speed: -1.0, ..ok.clone() }, "drivers[1].speed"),
        (pb::DriverState { desired_speed: 0.0, ..ok.clone() }, "drivers[1].desired_speed"),
        (pb::DriverState { risk_threshold: -0.5, ..ok.clone() }, "drivers[1].risk_threshold"),
        (pb::DriverState { risk_threshold: f32::INFINITY, ..ok.clone() }, "drivers[1].risk_threshold"),
        (
            pb::DriverState { leaders: vec![pb::Leader { gap: -3.0, speed: 10.0 }], ..ok.clone() },
            "drivers[1].leaders[0].gap",
        ),
        (
            pb::DriverState { leaders: vec![pb::Leader { gap: 3.0, speed: f32::NAN }], ..ok.clone() },
            "drivers[1].leaders[0].speed",
        ),
        (pb::DriverState { zone_speeds: vec![30.0, -2.0], ..ok.clone() }, "drivers[1].zone_speeds[1]"),
        (pb::DriverState { zone_speeds: vec![30.0; 5], ..ok.clone() }, "drivers[1].zone_speeds"),
        (pb::DriverState { speed_limit: Some(0.0), ..ok.clone() }, "drivers[1].speed_limit"),
        // Found by fuzzing: finite but unphysical values made features infinite.
        (pb::DriverState { speed_limit: Some(8e-44), ..ok.clone() }, "drivers[1].speed_limit"),
        (pb::DriverState { speed: 1.8e28, ..ok.clone() }, "drivers[1].speed"),
        (pb::DriverState { desired_speed: 1e30, ..ok.clone() }, "drivers[1].desired_speed"),
        (
            pb::DriverState { leaders: vec![pb::Leader { gap: 1e30, speed: 10.0 }], ..ok.clone() },
            "drivers[1].leaders[0].gap",
        ),
    ];
    for (bad, field) in cases {
        let e = c.act(pb::ActRequest { drivers: vec![ok.clone(), bad] }).await.unwrap_err();
        assert_eq!(e.code(), Code::InvalidArgument, "{field}");
        assert!(e.message().starts_with(field), "{field} not named in {:?}", e.message());
    }
    let too_many = vec![ok.clone(); MAX_DRIVERS_PER_REQUEST + 1];
    let e = c.act(pb::ActRequest { drivers: too_many }).await.unwrap_err();
    assert_eq!(e.code(), Code::InvalidArgument);
    assert!(e.message().contains("at most"), "{}", e.message());
    let r = c.act(pb::ActRequest { drivers: vec![] }).await.unwrap().into_inner();
    assert!(r.acceleration.is_empty(), "an empty request gets an empty answer");
    // More than two leaders: the first two are used.
    let three = pb::DriverState { leaders: vec![pb::Leader { gap: 40.0, speed: 30.0 }; 3], ..ok.clone() };
    let two = pb::DriverState { leaders: vec![pb::Leader { gap: 40.0, speed: 30.0 }; 2], ..ok };
    let r = c.act(pb::ActRequest { drivers: vec![three, two] }).await.unwrap().into_inner();
    assert_eq!(r.acceleration[0], r.acceleration[1]);
    let _ = stop.send(());
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn describe_health_and_reflection() {
    let (mut c, stop, addr) = start(trained().clone()).await;
    let d = c.describe(pb::DescribeRequest {}).await.unwrap().into_inner();
    assert_eq!(d.observation.len(), 11);
    assert_eq!(d.observation[0].name, "speed");
    assert!((d.speed_limit - 36.11).abs() < 1e-4);
    assert_eq!((d.max_acceleration, d.training_scenario.as_str(), d.sharing.as_str()), (5.0, "default", "shared"));
    assert_eq!(d.max_drivers_per_request as usize, MAX_DRIVERS_PER_REQUEST);
    assert_eq!(d.observation_layout, genepi_sim::OBSERVATION_LAYOUT);
    assert_eq!(d.observation[5].name, "leader_1_proximity");
    assert!(d.observation[5].scaling.contains("max(speed, 1)"), "{}", d.observation[5].scaling);
    assert!(d.safety_envelope && d.envelope_leader_deceleration_mps2 == 5.0 && d.envelope_standstill_margin_m == 2.0);
    let channel = Channel::from_shared(addr).unwrap().connect().await.unwrap();
    let mut health = tonic_health::pb::health_client::HealthClient::new(channel.clone());
    let r = health
        .check(tonic_health::pb::HealthCheckRequest { service: "genepi.v1.Policy".into() })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(r.status, tonic_health::pb::health_check_response::ServingStatus::Serving as i32);
    // Reflection in both versions (v1alpha is what Python's grpcio-reflection speaks) lists what this
    // server serves, and not the Replay or Learner services it does not.
    let (v1, v1alpha) = (list_v1(channel.clone()).await, list_v1alpha(channel).await);
    assert_eq!(v1, v1alpha);
    assert!(v1.contains(&"genepi.v1.Policy".to_owned()) && v1.contains(&"grpc.health.v1.Health".to_owned()), "{v1:?}");
    assert!(!v1.iter().any(|s| s == "genepi.v1.Replay" || s == "genepi.v1.Learner"), "{v1:?}");
    let _ = stop.send(());
}

/// The services a reflection service of version `$v` (`v1`, `v1alpha`: the same messages in two
/// packages) lists, sorted.
macro_rules! list_services {
    ($name:ident, $v:ident) => {
        async fn $name(channel: Channel) -> Vec<String> {
            use tonic_reflection::pb::$v::{
                ServerReflectionRequest, server_reflection_client::ServerReflectionClient,
                server_reflection_request::MessageRequest, server_reflection_response::MessageResponse,
            };
            let list = MessageRequest::ListServices(String::new());
            let req = ServerReflectionRequest { host: String::new(), message_request: Some(list) };
            let mut c = ServerReflectionClient::new(channel);
            let mut answers = c.server_reflection_info(tokio_stream::iter(vec![req])).await.unwrap().into_inner();
            let answer = answers.message().await.unwrap().unwrap().message_response;
            let Some(MessageResponse::ListServicesResponse(l)) = answer else {
                panic!("not a service list: {answer:?}")
            };
            let mut names: Vec<String> = l.service.into_iter().map(|s| s.name).collect();
            names.sort();
            names
        }
    };
}
list_services!(list_v1, v1);
list_services!(list_v1alpha, v1alpha);

#[test]
fn a_checkpoint_for_other_networks_is_refused_at_start() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.safetensors");
    let other = genepi_policy::NetworkConfig { observation_dim: 12, monotone_inputs: vec![], ..Default::default() };
    let set = PolicySet::init(&other, genepi_policy::Sharing::Shared, 1, 1, &candle_core::Device::Cpu).unwrap();
    std::fs::write(&path, set.to_bytes().unwrap()).unwrap();
    let err = genepi_learner::checkpoint::load_policy(&path, None).unwrap_err().to_string();
    assert!(err.contains("12 observation floats"), "{err}");
    std::fs::write(&path, b"garbage").unwrap();
    let err = genepi_learner::checkpoint::load_policy(&path, None).unwrap_err().to_string();
    assert!(err.contains("not a usable policy"), "{err}");
}

#[test]
fn a_policy_of_another_layout_is_refused_by_a_server_that_promises_one() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("paper.safetensors");
    // A layout-2 policy: the paper profile's network and what it trains on.
    let cfg = Config::of_profile(genepi_run::config::Profile::Paper);
    let mut set =
        PolicySet::init(&cfg.network, genepi_policy::Sharing::Shared, 1, 1, &candle_core::Device::Cpu).unwrap();
    set.training = Some(cfg.training_info());
    std::fs::write(&path, set.to_bytes().unwrap()).unwrap();
    let load = |layout| genepi_learner::checkpoint::load_policy(&path, layout);
    let err = load(Some(genepi_sim::Layout::Monotone)).unwrap_err().to_string();
    assert!(err.contains("layout 2") && err.contains("layout 3"), "{err}");
    // Without a promise it serves the file's own layout, and says which.
    let served = load(None).unwrap();
    assert_eq!(served.layout(), genepi_sim::Layout::PaperFloor);
    assert!(load(Some(genepi_sim::Layout::PaperFloor)).is_ok());
    // And a file that says nothing of its layout (written before layouts were recorded) is layout 2.
    set.training = None;
    let old = PolicySet::from_bytes(&set.to_bytes().unwrap(), &candle_core::Device::Cpu).unwrap();
    assert_eq!(old.layout(), genepi_sim::Layout::PaperFloor);
}
