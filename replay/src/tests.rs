//! Behaviour of tables: storage order, samplers, limiter, checkpoints, bad input.

use crate::checkpoint;
use crate::{Error, RateLimiterConfig, SampledBatch, SamplerConfig, Table, TableConfig};
use genepi_proto::Transitions;
use genepi_proto::transitions::TransitionRef;
use std::collections::HashMap;
use std::sync::Arc;
use std::time::Duration;

/// `n` transitions numbered from `first`: observation `[k, k+0.5]`, agent `k`, version `k`.
fn batch(first: usize, n: usize) -> Transitions {
    let mut t = Transitions::with_capacity(2, 1, n);
    for k in first..first + n {
        let f = k as f32;
        t.push(TransitionRef {
            observation: &[f, f + 0.5],
            action: &[0.1],
            reward: f,
            discount: 0.85,
            next_observation: &[f + 1.0, f],
            agent_id: k as u32,
            policy_version: k as u64,
        })
        .unwrap();
    }
    t
}

fn config(capacity: usize, limiter: RateLimiterConfig) -> TableConfig {
    TableConfig {
        name: "t".into(),
        capacity,
        observation_dim: 2,
        action_dim: 1,
        rate_limiter: limiter,
        ..Default::default()
    }
}

#[test]
fn ring_wraps_around_oldest_first() {
    let t = Table::new(config(5, RateLimiterConfig::min_size(1)), 1).unwrap();
    t.insert(&batch(0, 3), None).unwrap();
    t.insert(&batch(3, 5), None).unwrap();
    let (items, keys, _) = t.items();
    assert_eq!(keys, vec![3, 4, 5, 6, 7]);
    assert_eq!(items.agent_id, vec![3, 4, 5, 6, 7]);
    assert_eq!(items.get(0).unwrap().observation, &[3.0, 3.5]);
    let info = t.info();
    assert_eq!((info.size, info.inserted, info.removed), (5, 8, 3));
}

#[test]
fn uniform_sampling_reaches_every_item() {
    let t = Table::new(config(50, RateLimiterConfig::min_size(1)), 2).unwrap();
    t.insert(&batch(0, 50), None).unwrap();
    let mut seen = vec![0usize; 50];
    let mut out = SampledBatch::default();
    for _ in 0..200 {
        t.sample_into(16, &mut out, None).unwrap();
        assert_eq!(out.len(), 16);
        assert!(out.weights.iter().all(|&w| w == 1.0));
        assert!(out.probabilities.iter().all(|&p| (p - 1.0 / 50.0).abs() < 1e-12));
        for (i, &k) in out.keys.iter().enumerate() {
            seen[k as usize] += 1;
            // The sampled row is the stored item of that key.
            assert_eq!(out.transitions.agent_id[i] as u64, k);
        }
    }
    assert!(seen.iter().all(|&c| c > 20), "{seen:?}");
}

#[test]
fn prioritized_frequencies_match_priorities_and_weights_are_right() {
    let cfg = TableConfig {
        sampler: SamplerConfig::Prioritized { alpha: 1.0, beta: 1.0 },
        ..config(4, RateLimiterConfig::min_size(1))
    };
    let t = Table::new(cfg, 3).unwrap();
    t.insert(&batch(0, 4), None).unwrap();
    assert_eq!(t.update_priorities(&[0, 1, 2, 3, 99], &[1.0, 2.0, 3.0, 4.0, 5.0]).unwrap(), 4);
    let mut counts: HashMap<u64, usize> = HashMap::new();
    let mut out = SampledBatch::default();
    let draws = 40_000;
    for _ in 0..draws / 100 {
        t.sample_into(100, &mut out, None).unwrap();
        for (i, &k) in out.keys.iter().enumerate() {
            *counts.entry(k).or_default() += 1;
            let p = (k + 1) as f64 / 10.0;
            assert!((out.probabilities[i] - p).abs() < 1e-9);
        }
        // β = 1: w ∝ 1/(N·p), normalised by the batch maximum (the smallest p present).
        let pmin = out.probabilities.iter().copied().fold(1.0, f64::min);
        for (i, &p) in out.probabilities.iter().enumerate() {
            assert!((out.weights[i] as f64 - pmin / p).abs() < 1e-5);
        }
    }
    for k in 0..4u64 {
        let f = counts[&k] as f64 / draws as f64;
        let p = (k + 1) as f64 / 10.0;
        // 4 σ of a binomial proportion at 40k draws is below 0.01.
        assert!((f - p).abs() < 0.01, "key {k}: frequency {f}, priority share {p}");
    }
    // Alpha flattens: α = 0 is uniform.
    let cfg = TableConfig {
        sampler: SamplerConfig::Prioritized { alpha: 0.0, beta: 0.4 },
        ..config(4, RateLimiterConfig::min_size(1))
    };
    let t = Table::new(cfg, 3).unwrap();
    t.insert(&batch(0, 4), None).unwrap();
    t.update_priorities(&[0, 3], &[1.0, 100.0]).unwrap();
    t.sample_into(8, &mut out, None).unwrap();
    assert!(out.probabilities.iter().all(|&p| (p - 0.25).abs() < 1e-12));
}

#[test]
fn priority_updates_are_checked() {
    let t = Table::new(config(4, RateLimiterConfig::min_size(1)), 1).unwrap();
    assert!(matches!(t.update_priorities(&[0], &[1.0]), Err(Error::InvalidArgument { .. })), "uniform table");
    let cfg = TableConfig { sampler: SamplerConfig::prioritized(), ..config(4, RateLimiterConfig::min_size(1)) };
    let t = Table::new(cfg, 1).unwrap();
    match t.update_priorities(&[0, 1], &[1.0, f64::NAN]) {
        Err(Error::InvalidArgument { field, .. }) => assert_eq!(field, "priority[1]"),
        other => panic!("{other:?}"),
    }
    assert!(t.update_priorities(&[0], &[1.0, 2.0]).is_err());
}

#[test]
fn max_times_sampled_removes_items() {
    let cfg = TableConfig { max_times_sampled: Some(2), ..config(10, RateLimiterConfig::min_size(1)) };
    let t = Table::new(cfg, 4).unwrap();
    t.insert(&batch(0, 3), None).unwrap();
    let mut out = SampledBatch::default();
    t.sample_into(6, &mut out, Some(Duration::from_millis(100))).unwrap();
    assert_eq!(t.size(), 0, "3 items × 2 samples each");
    let mut per_key: HashMap<u64, usize> = HashMap::new();
    for &k in &out.keys {
        *per_key.entry(k).or_default() += 1;
    }
    assert!(per_key.values().all(|&c| c == 2), "{per_key:?}");
    // With nothing left, a sample waits and times out with a clear error.
    match t.sample_into(1, &mut out, Some(Duration::from_millis(20))) {
        Err(Error::Timeout { op, done, wanted, .. }) => assert_eq!((op, done, wanted), ("sample", 0, 1)),
        other => panic!("{other:?}"),
    }
    // Removed items' FIFO entries do not grow memory: many insert/sample rounds stay bounded.
    for r in 0..200 {
        t.insert(&batch(3 + 3 * r, 3), None).unwrap();
        t.sample_into(6, &mut out, None).unwrap();
    }
    assert!(t.lock().fifo.len() <= 2 * 16 + 3);
}

#[test]
fn limiter_blocks_and_unblocks_at_the_band_edges() {
    // SPI 1, min size 2, error buffer 1: band [1, 3].
    let lim = RateLimiterConfig { min_size_to_sample: 2, samples_per_insert: Some(1.0), error_buffer: 1.0 };
    let t = Arc::new(Table::new(config(100, lim), 5).unwrap());
    let short = Some(Duration::from_millis(30));
    match t.sample_into(1, &mut SampledBatch::default(), short) {
        Err(Error::Timeout { op: "sample", .. }) => {}
        other => panic!("below the minimum size a sample must wait: {other:?}"),
    }
    t.insert(&batch(0, 3), short).unwrap(); // 2 free below min size, then diff 2 → 3
    match t.insert(&batch(3, 1), short) {
        Err(Error::Timeout { op: "insert", done: 0, .. }) => {}
        other => panic!("diff 3 + 1 > 3 must block: {other:?}"),
    }
    let status: tonic::Status = t.insert(&batch(3, 1), short).unwrap_err().into();
    assert_eq!(status.code(), tonic::Code::DeadlineExceeded);
    assert!(status.message().contains("rate limiter"), "{}", status.message());
    // A blocked insert is released by a sample from another thread.
    let t2 = Arc::clone(&t);
    let inserter = std::thread::spawn(move || t2.insert(&batch(3, 1), Some(Duration::from_secs(10))));
    std::thread::sleep(Duration::from_millis(20));
    t.sample_into(1, &mut SampledBatch::default(), short).unwrap(); // diff 3 → 2
    assert_eq!(inserter.join().unwrap().unwrap(), 1); // diff 2 → 3
    t.sample_into(2, &mut SampledBatch::default(), short).unwrap(); // diff 3 → 1
    match t.sample_into(1, &mut SampledBatch::default(), short) {
        Err(Error::Timeout { op: "sample", .. }) => {}
        other => panic!("diff 1 − 1 < 1 must block: {other:?}"),
    }
    let info = t.info();
    assert!(info.limiter.insert_waits >= 3 && info.limiter.sample_waits >= 2);
    // A batch larger than the band goes through item by item as samples make room.
    let t2 = Arc::clone(&t);
    let sampler =
        std::thread::spawn(move || t2.sample_into(8, &mut SampledBatch::default(), Some(Duration::from_secs(10))));
    t.insert(&batch(10, 8), Some(Duration::from_secs(10))).unwrap();
    sampler.join().unwrap().unwrap();
}

#[tokio::test]
async fn async_waits_unblock_without_blocking_the_runtime() {
    let t = Arc::new(Table::new(config(100, RateLimiterConfig::min_size(4)), 6).unwrap());
    let t2 = Arc::clone(&t);
    let sampler = tokio::spawn(async move {
        let mut out = SampledBatch::default();
        t2.sample_async(4, &mut out, Some(Duration::from_secs(10))).await.map(|_| out.len())
    });
    tokio::time::sleep(Duration::from_millis(20)).await;
    t.insert_marked_async(&batch(0, 4), None, None).await.unwrap();
    assert_eq!(sampler.await.unwrap().unwrap(), 4);
    let mut out = SampledBatch::default();
    t.close();
    assert!(matches!(t.sample_async(200, &mut out, None).await, Err(Error::Closed(_)) | Ok(())));
}

#[test]
fn bad_batches_store_nothing() {
    let t = Table::new(config(10, RateLimiterConfig::min_size(1)), 1).unwrap();
    t.insert(&batch(0, 2), None).unwrap();
    let before = t.items();
    let mut wrong_dim = batch(2, 2);
    wrong_dim.observation_dim = 1;
    wrong_dim.observation.truncate(2);
    wrong_dim.next_observation.truncate(2);
    let mut nan = batch(2, 2);
    nan.reward[1] = f32::NAN;
    let mut discount = batch(2, 2);
    discount.discount[0] = -0.1;
    let mut ragged = batch(2, 2);
    ragged.agent_id.pop();
    for (b, field) in [
        (wrong_dim, "observation_dim"),
        (nan, "reward[1]"),
        (discount, "discount[0]"),
        (ragged, "agent_id"),
        (batch(0, 0), "size"),
    ] {
        match t.insert(&b, None) {
            Err(Error::InvalidArgument { field: f, .. }) => assert_eq!(f, field),
            other => panic!("{field}: {other:?}"),
        }
    }
    assert_eq!(t.items(), before, "the table is unchanged");
    assert_eq!(t.info().rejected_batches, 5);
}

#[test]
fn checkpoint_round_trip_restores_items_counters_and_samples_at_once() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("t.replay");
    let lim = RateLimiterConfig { min_size_to_sample: 5, samples_per_insert: Some(1.0), error_buffer: 4.0 };
    let cfg = TableConfig { sampler: SamplerConfig::prioritized(), ..config(8, lim) };
    let t = Table::new(cfg.clone(), 9).unwrap();
    for r in 0..6 {
        t.insert(&batch(2 * r, 2), Some(Duration::from_secs(1))).unwrap();
        let _ = t.sample(2, Some(Duration::from_millis(5)));
    }
    t.update_priorities(&[6, 7], &[3.0, 0.5]).unwrap();
    let items = checkpoint::write(&t, &path).unwrap();
    assert_eq!(items, 8);
    let restored = checkpoint::read(&path, &cfg).unwrap();
    assert_eq!(restored.items(), t.items(), "items, keys and times sampled");
    let (a, b) = (t.info(), restored.info());
    assert_eq!((a.size, a.inserted, a.sampled, a.removed), (b.size, b.inserted, b.sampled, b.removed));
    assert_eq!(a.limiter, b.limiter);
    // A checkpoint of an open table is not its final one: the restore counts as after a crash.
    assert_eq!((a.crash_restores, b.crash_restores), (0, 1));
    restored.lock().crash_restores = 0;
    // Checkpoint bytes are a pure function of the state.
    assert_eq!(checkpoint::encode(&t), checkpoint::encode(&restored));
    restored.lock().crash_restores = 1;
    // The checkpoint of a closed table (its shard stopping) is final: restoring it counts no crash.
    t.close();
    checkpoint::write(&t, &path).unwrap();
    assert_eq!(checkpoint::read(&path, &cfg).unwrap().info().crash_restores, 0);
    // Sampling works at once, with no new insert, and draws stored items with their priorities.
    let y = restored.sample(3, Some(Duration::from_millis(50))).unwrap();
    let (stored, keys, _) = restored.items();
    for (i, k) in y.keys.iter().enumerate() {
        let at = keys.iter().position(|x| x == k).expect("a stored key");
        assert_eq!(y.transitions.get(i).unwrap(), stored.get(at).unwrap());
    }
    let c = restored.lock();
    let priority_of = |key: u64| c.live_slots().find(|&s| c.key[s] == key).map(|s| c.priority[s]);
    assert_eq!((priority_of(6), priority_of(7)), (Some(3.0), Some(0.5)), "priorities survive the restore");
}

#[test]
fn corrupt_truncated_or_mismatched_checkpoints_are_refused() {
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("t.replay");
    let cfg = config(8, RateLimiterConfig::min_size(1));
    let t = Table::new(cfg.clone(), 1).unwrap();
    t.insert(&batch(0, 5), None).unwrap();
    checkpoint::write(&t, &path).unwrap();
    let good = std::fs::read(&path).unwrap();
    let bad = dir.path().join("bad.replay");
    let check = |bytes: &[u8], want: &str| {
        std::fs::write(&bad, bytes).unwrap();
        match checkpoint::read(&bad, &cfg) {
            Err(Error::Checkpoint { problem, .. }) => assert!(problem.contains(want), "{problem}"),
            other => panic!("{want}: {other:?}"),
        }
    };
    let mut flipped = good.clone();
    let mid = flipped.len() / 2 + 7;
    flipped[mid] ^= 0x40;
    check(&flipped, "checksum");
    check(&good[..good.len() - 9], "checksum");
    check(&good[..10], "truncated");
    let mut magic = good.clone();
    magic[0] = b'X';
    check(&magic, "magic");
    let other = TableConfig { observation_dim: 3, ..cfg.clone() };
    assert!(matches!(checkpoint::decode(&good, &other, &path), Err(Error::Checkpoint { .. })));
    let small = TableConfig { capacity: 2, ..cfg.clone() };
    assert!(matches!(checkpoint::decode(&good, &small, &path), Err(Error::Checkpoint { .. })));
    assert!(!dir.path().join("t.tmp").exists(), "no temporary file left behind");
}

#[test]
fn partial_inserts_and_whole_batch_samples() {
    // SPI 1, min size 2, error buffer 4: band [−2, 6].
    let lim = RateLimiterConfig { min_size_to_sample: 2, samples_per_insert: Some(1.0), error_buffer: 4.0 };
    let t = Table::new(config(100, lim), 7).unwrap();
    let b = batch(0, 10);
    // 2 free inserts below the minimum size, then diff 2 → 6: 4 more.
    let next = t.insert_some(&b, 0, Duration::from_millis(5)).unwrap();
    assert_eq!(next, 6);
    let mut out = SampledBatch::default();
    // A batch of 8 could wait forever in a band of 8 with SPI 1: refused up front.
    assert!(matches!(t.try_sample_into(8, &mut out, Duration::ZERO), Err(Error::InvalidArgument { .. })));
    // diff 6 − 5 ≥ −2: admitted whole; another 5 would leave the band, so nothing is drawn.
    assert!(t.try_sample_into(5, &mut out, Duration::ZERO).unwrap());
    assert_eq!(out.len(), 5);
    assert!(!t.try_sample_into(5, &mut out, Duration::from_millis(5)).unwrap());
    assert!(out.is_empty());
    assert_eq!(t.info().sampled, 5);
    // The rest of the batch goes in from where it stopped.
    assert_eq!(t.insert_some(&b, next, Duration::from_millis(5)).unwrap(), 10);
    assert_eq!(t.items().0.agent_id, (0..10).collect::<Vec<u32>>());
}

#[test]
fn all_zero_priorities_sample_uniformly_with_finite_weights() {
    let cfg = TableConfig { sampler: SamplerConfig::prioritized(), ..config(10, RateLimiterConfig::min_size(1)) };
    let t = Table::new(cfg, 3).unwrap();
    t.insert(&batch(0, 4), None).unwrap();
    let (_, keys, _) = t.items();
    assert_eq!(t.update_priorities(&keys, &[0.0; 4]).unwrap(), 4);
    let b = t.sample(8, None).unwrap();
    assert!(b.probabilities.iter().all(|p| p.is_finite() && *p > 0.0), "{:?}", b.probabilities);
    assert!(b.weights.iter().all(|w| w.is_finite()), "{:?}", b.weights);
    assert!((b.probabilities[0] - 0.25).abs() < 1e-12, "uniform over 4 items");
}

#[test]
fn table_names_are_plain_file_names() {
    for bad in ["../../x", "a/b", ".hidden", "", "tab\tle", &"n".repeat(65)] {
        let cfg = TableConfig { name: bad.to_owned(), ..config(10, RateLimiterConfig::min_size(1)) };
        let e = cfg.validate().unwrap_err().to_string();
        assert!(e.contains("name"), "{bad:?}: {e}");
    }
    for good in ["shared", "agent-12", "t_1.v2"] {
        TableConfig { name: good.to_owned(), ..config(10, RateLimiterConfig::min_size(1)) }.validate().unwrap();
    }
}

#[test]
fn a_shard_refuses_a_bad_checkpoint_dir_and_a_memory_budget_it_cannot_keep_at_start() {
    use crate::{ReplayServerConfig, TableSet, TableSpec};
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("a-file");
    std::fs::write(&file, b"x").unwrap();
    let cfg = ReplayServerConfig { checkpoint_dir: Some(file), ..Default::default() };
    let e = TableSet::open(&cfg).unwrap_err().to_string();
    assert!(e.contains("checkpoint_dir") && e.contains("not a directory"), "{e}");
    let huge = ReplayServerConfig {
        tables: vec![TableSpec { capacity: 4_000_000_000, ..Default::default() }],
        ..Default::default()
    };
    let e = huge.validate().unwrap_err().to_string();
    assert!(e.contains("capacity") && e.contains("budget") && e.contains("MiB"), "{e}");
    ReplayServerConfig { memory_budget_mib: 1 << 20, ..huge }.validate().unwrap();
}

#[tokio::test]
async fn a_sample_that_times_out_or_cannot_fit_spends_nothing() {
    // SPI 1, min size 2, error buffer 3: band [−1, 5]; whole batches of up to 5 fit.
    let lim = RateLimiterConfig { min_size_to_sample: 2, samples_per_insert: Some(1.0), error_buffer: 3.0 };
    let t = Table::new(config(100, lim), 5).unwrap();
    t.insert(&batch(0, 3), None).unwrap(); // diff 3
    let mut out = SampledBatch::default();
    // 4 of 5 could be drawn now; the whole batch cannot: nothing is drawn before the timeout.
    match t.sample_async(5, &mut out, Some(Duration::from_millis(30))).await {
        Err(Error::Timeout { op: "sample", .. }) => {}
        other => panic!("{other:?}"),
    }
    assert_eq!(t.info().sampled, 0, "a timed-out sample spends no samples");
    // Wider than the band can ever admit at once: refused up front.
    let e = t.sample_async(6, &mut out, None).await.unwrap_err();
    assert!(matches!(e, Error::InvalidArgument { ref field, .. } if field == "batch_size"), "{e}");
    t.sample_async(3, &mut out, None).await.unwrap();
    assert_eq!(t.info().sampled, 3);
}

#[tokio::test]
async fn a_partial_insert_says_what_it_stored_and_a_resend_stores_each_row_once() {
    use crate::Mark;
    // SPI 1, min size 2, error buffer 1.5: band [0.5, 3.5]; 2 free rows then one more fits.
    let lim = RateLimiterConfig { min_size_to_sample: 2, samples_per_insert: Some(1.0), error_buffer: 1.5 };
    let t = Table::new(config(100, lim), 5).unwrap();
    let b = batch(0, 10);
    let mark = Mark::of("actor-1#7", 4, 0).unwrap();
    let e = t.insert_marked_async(&b, mark, Some(Duration::from_millis(30))).await.unwrap_err();
    assert!(matches!(e.error, Error::Timeout { done: 3, .. }), "{:?}", e.error);
    assert_eq!((e.held, t.size()), (3, 3));
    // The whole batch again (the reply was lost): the 3 stored rows are skipped.
    let mut out = SampledBatch::default();
    t.sample_async(2, &mut out, None).await.unwrap(); // diff 3 → 1: room for 2
    let e = t.insert_marked_async(&b, mark, Some(Duration::from_millis(30))).await.unwrap_err();
    assert_eq!((e.held, t.size()), (5, 5));
    // The rest from row 5: stored once; then a resend of everything stores nothing.
    let mut rest = b.clone();
    rest.drop_front(5);
    let unlimited = Table::new(config(100, RateLimiterConfig::min_size(1)), 1).unwrap();
    for table in [&unlimited] {
        let first = table.insert_marked_async(&b, mark, None).await.unwrap();
        assert_eq!((first.stored, first.duplicates), (10, 0));
        let again = table.insert_marked_async(&rest, Mark::of("actor-1#7", 4, 5).unwrap(), None).await.unwrap();
        assert_eq!((again.stored, again.duplicates), (0, 5));
        let other = table.insert_marked_async(&b, Mark::of("actor-2#1", 4, 0).unwrap(), None).await.unwrap();
        assert_eq!(other.stored, 10, "another writer's batch 4 is another batch");
        assert_eq!(table.size(), 20);
        assert_eq!(table.info().duplicates, 5);
    }
    let (items, _, _) = t.items();
    assert_eq!(items.agent_id, [0, 1, 2, 3, 4], "rows in order, none twice");
}

#[tokio::test]
async fn a_resend_to_a_table_restored_from_a_checkpoint_that_holds_its_rows_is_not_stored_twice() {
    use crate::Mark;
    let dir = tempfile::tempdir().unwrap();
    let cfg = config(100, RateLimiterConfig::min_size(1));
    let t = Table::new(cfg.clone(), 1).unwrap();
    let b = batch(0, 10);
    let mut rest = b.clone();
    rest.drop_front(4);
    // Rows 0..4 of batch 3 stored (its reply was lost, say), then the table checkpointed and restored.
    t.insert_marked_async(&batch(0, 4), Mark::of("actor-1#9", 3, 0).unwrap(), None).await.unwrap();
    let path = dir.path().join("t.ckpt");
    checkpoint::write(&t, &path).unwrap();
    let restored = checkpoint::read(&path, &cfg).unwrap();
    restored.lock().crash_restores = 0;
    assert_eq!(checkpoint::encode(&t), checkpoint::encode(&restored), "the memory round-trips exactly");
    assert_eq!(restored.info().writers, [("actor-1#9".to_owned(), 4)], "rows held per writer");
    // The whole batch again, as its writer resends it: only rows 4..10 are new.
    let again = restored.insert_marked_async(&b, Mark::of("actor-1#9", 3, 0).unwrap(), None).await.unwrap();
    assert_eq!((again.stored, again.duplicates), (6, 4));
    let twice = restored.insert_marked_async(&rest, Mark::of("actor-1#9", 3, 4).unwrap(), None).await.unwrap();
    assert_eq!((twice.stored, twice.duplicates), (0, 6));
    let (items, _, _) = restored.items();
    assert_eq!(items.agent_id, (0..10).collect::<Vec<u32>>(), "every row once, in order");
    assert_eq!(restored.info().writers, [("actor-1#9".to_owned(), 10)]);
    // A checkpoint whose memory breaks the table's bounds is refused (the CRC recomputed over it).
    let bytes = std::fs::read(&path).unwrap();
    let from = bytes.windows(7).position(|w| w == b"[[0,4]]").expect("the ranges in the header");
    let mut bad = bytes[..bytes.len() - 4].to_vec();
    bad[from..from + 7].copy_from_slice(b"[[4,0]]");
    let crc = crc32fast::hash(&bad);
    bad.extend_from_slice(&crc.to_le_bytes());
    match checkpoint::decode(&bad, &cfg, &path) {
        Err(e) => assert!(e.to_string().contains("bad writers"), "{e}"),
        Ok(_) => panic!("a memory with an empty range was accepted"),
    }
}

#[test]
fn a_poll_out_of_time_is_no_wait_a_timed_out_call_is_one() {
    // The one wait rule of every call: polls with no time left return without counting a wait (the
    // learner polls with zero timeouts); calls that fail with a timeout were held, and count once.
    let t = Table::new(config(8, RateLimiterConfig::min_size(2)), 1).unwrap();
    let mut out = SampledBatch::default();
    assert!(!t.try_sample_into(1, &mut out, Duration::ZERO).unwrap());
    assert_eq!(t.info().limiter.sample_waits, 0);
    assert!(matches!(t.sample_into(1, &mut out, Some(Duration::ZERO)), Err(Error::Timeout { op: "sample", .. })));
    assert!(matches!(t.sample_into(1, &mut out, Some(Duration::from_millis(5))), Err(Error::Timeout { .. })));
    assert_eq!(t.info().limiter.sample_waits, 2);
    t.insert(&batch(0, 2), None).unwrap();
    assert!(t.try_sample_into(1, &mut out, Duration::ZERO).unwrap());
    // A closed table ends a call that would wait, before its time is looked at.
    let empty = Table::new(config(8, RateLimiterConfig::min_size(2)), 1).unwrap();
    empty.close();
    assert!(matches!(empty.sample_into(1, &mut out, None), Err(Error::Closed(_))));
    assert!(matches!(empty.try_sample_into(1, &mut out, Duration::ZERO), Err(Error::Closed(_))));
    assert_eq!(empty.info().limiter.sample_waits, 0);
}

/// A periodic checkpoint still writing when the final one starts (its blocking task outlives the
/// aborted timer) must not share the `.tmp` file with it: calls at the same time write in turn.
#[test]
fn checkpoints_at_the_same_time_write_one_after_the_other() {
    let dir = tempfile::tempdir().unwrap();
    let lim = RateLimiterConfig { min_size_to_sample: 1, samples_per_insert: None, error_buffer: 4.0 };
    let cfg = config(4096, lim);
    let set = Arc::new(crate::tables::TableSet::restore(vec![cfg.clone()], Some(dir.path().to_path_buf()), 1).unwrap());
    set.get("t").unwrap().insert(&batch(0, 4096), Some(Duration::from_secs(1))).unwrap();
    let writers: Vec<_> = (0..4)
        .map(|_| {
            let set = set.clone();
            std::thread::spawn(move || (0..10).map(|_| set.checkpoint().map(|(_, items)| items)).collect::<Vec<_>>())
        })
        .collect();
    for w in writers {
        for r in w.join().unwrap() {
            assert_eq!(r.unwrap(), 4096);
        }
    }
    let restored = checkpoint::read(&dir.path().join("t.replay"), &cfg).unwrap();
    assert_eq!(restored.items(), set.get("t").unwrap().items());
}
