//! Every request message genepi's servers take, decoded from arbitrary bytes and validated as the
//! servers validate it: no input may panic, and what validation accepts must be usable.
#![no_main]

use genepi_learner::reports;
use genepi_proto::{Transitions, pb};
use genepi_replay::{Mark, RateLimiterConfig, SamplerConfig, Table, TableConfig};
use libfuzzer_sys::fuzz_target;
use prost::Message;

fn table() -> Table {
    let cfg = TableConfig {
        capacity: 64,
        sampler: SamplerConfig::prioritized(),
        rate_limiter: RateLimiterConfig::min_size(1),
        ..Default::default()
    };
    Table::new(cfg, 1).unwrap()
}

fuzz_target!(|data: &[u8]| {
    let Some((&kind, bytes)) = data.split_first() else { return };
    match kind % 6 {
        0 => {
            let Ok(m) = pb::TransitionBatch::decode(bytes) else { return };
            let (w, s, o) = (m.writer.clone(), m.sequence, m.offset);
            let mark = Mark::of(&w, s, o);
            if let Ok(t) = Transitions::try_from(m) {
                // Accepted batches hold only finite values of the declared shape: a table takes them.
                t.validate().expect("accepted batches validate");
                if t.observation_dim == 11 && t.action_dim == 1 && !t.is_empty() {
                    let table = table();
                    let rt = tokio::runtime::Builder::new_current_thread().enable_time().build().unwrap();
                    let r = rt.block_on(table.insert_marked_async(&t, mark.ok().flatten(), None));
                    assert!(r.is_ok(), "a valid batch is stored");
                }
            }
        }
        1 => {
            let Ok(m) = pb::UpdatePrioritiesRequest::decode(bytes) else { return };
            let table = table();
            let _ = table.update_priorities(&m.key, &m.priority);
        }
        2 => {
            let Ok(r) = pb::EpisodeReport::decode(bytes) else { return };
            if reports::validate(&r).is_ok()
                && let Some(ev) = r.evaluation
            {
                let j = reports::judge(ev, &reports::Criteria::default(), false, false);
                assert!(j.mean_score.is_finite());
            }
        }
        3 => {
            let Ok(a) = pb::ActRequest::decode(bytes) else { return };
            for (i, d) in a.drivers.iter().enumerate() {
                if let Ok(s) = genepi_policy::service::driver_state(i, d, genepi_sim::RoadConfig::default().speed_limit) {
                    let o = genepi_sim::observe(&s, genepi_sim::Layout::DEFAULT);
                    assert!(o.iter().all(|v| v.is_finite()), "{s:?} gives {o:?}");
                }
            }
        }
        4 => {
            let _ = pb::SampleRequest::decode(bytes);
            let _ = pb::ParametersRequest::decode(bytes);
        }
        _ => {
            let _ = pb::InsertSummary::decode(bytes);
            let _ = pb::StatusRequest::decode(bytes);
        }
    }
});
