//! `genepi train`, embedded: the actor loop, the replay tables, the learner and the evaluator as
//! threads of one process, joined by narrow interfaces (a table's insert and sample, a latest-only
//! parameter slot, a channel of evaluation results), so that putting gRPC between them is mechanical.
//!
//! The learner's tensor work runs on its own OS thread inside a rayon pool of `learner.threads`
//! threads; back-pressure comes from each table's rate limiter, never from memory growth.

use crate::config::Config;
use crate::run::{MetricsWriter, Summary};
use anyhow::{Context, Result, anyhow};
use genepi_actor::{Actor, Discrimination, Evaluator, RoundResult};
use genepi_learner::Learner;
use genepi_policy::PolicySet;
use genepi_replay::{Error as ReplayError, SampledBatch, Table};
use std::path::Path;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc;
use std::sync::{Arc, Mutex, PoisonError};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

/// The newest published policy set; readers never see a backlog, only the latest.
#[derive(Debug)]
pub struct ParameterSlot {
    latest: Mutex<Arc<PolicySet>>,
    version: AtomicU64,
}

impl ParameterSlot {
    /// A slot holding `initial` (version 0).
    pub fn new(initial: PolicySet) -> Self {
        Self { version: AtomicU64::new(initial.version), latest: Mutex::new(Arc::new(initial)) }
    }

    /// Replaces the content with a newer set.
    pub fn publish(&self, set: PolicySet) {
        let v = set.version;
        *self.latest.lock().unwrap_or_else(PoisonError::into_inner) = Arc::new(set);
        self.version.store(v, Ordering::Release);
    }

    /// The version of the latest set.
    pub fn version(&self) -> u64 {
        self.version.load(Ordering::Acquire)
    }

    /// The latest set.
    pub fn latest(&self) -> Arc<PolicySet> {
        self.latest.lock().unwrap_or_else(PoisonError::into_inner).clone()
    }
}

/// Loss sums since the last read.
#[derive(Debug, Default, Clone, Copy)]
struct LossSums {
    critic: f64,
    actor: f64,
    q: f64,
    n: u64,
}

/// State shared by the threads.
#[derive(Debug, Default)]
struct Shared {
    stop: AtomicBool,
    learner_steps: AtomicU64,
    decisions: AtomicU64,
    losses: Mutex<LossSums>,
    error: Mutex<Option<String>>,
}

impl Shared {
    fn fail(&self, who: &str, e: impl std::fmt::Display) {
        let mut err = self.error.lock().unwrap_or_else(PoisonError::into_inner);
        if err.is_none() {
            *err = Some(format!("{who}: {e}"));
        }
        self.stop.store(true, Ordering::Release);
    }

    fn stopped(&self) -> bool {
        self.stop.load(Ordering::Acquire)
    }
}

/// An evaluation round as the evaluator reports it.
#[derive(Debug, Clone)]
pub struct EvalEvent {
    /// Seconds since training started, at the end of the round.
    pub wall_s: f64,
    /// Policy version evaluated.
    pub version: u64,
    /// Learner step of the evaluated weights.
    pub learner_step: u64,
    /// The round.
    pub round: RoundResult,
    /// The discrimination checks, once converged.
    pub discrimination: Option<Discrimination>,
}

/// Live figures for progress displays.
#[derive(Debug, Clone, Default)]
pub struct Progress {
    /// Seconds since the start.
    pub elapsed_s: f64,
    /// Learner steps.
    pub learner_steps: u64,
    /// Agent decisions.
    pub decisions: u64,
    /// Items over every table.
    pub replay_size: usize,
    /// Latest evaluation.
    pub latest: Option<EvalEvent>,
}

/// Trains as `cfg` says and writes the run folder `out` (config.toml, metrics.csv,
/// policy.safetensors, summary.json). `on_progress` is called about five times a second.
pub fn train(cfg: &Config, out: &Path, mut on_progress: impl FnMut(&Progress)) -> Result<Summary> {
    cfg.validate_training()?;
    std::fs::create_dir_all(out).with_context(|| format!("creating run folder {}", out.display()))?;
    std::fs::write(out.join("config.toml"), toml::to_string(cfg)?)?;
    let run = &cfg.run;
    let segment = cfg.segment();
    let learner = Learner::new(cfg.learner.clone(), cfg.network.clone(), run.sharing, run.agents, run.seed)?;
    let initial = learner.policy_set()?;
    let tables: Vec<Arc<Table>> = (0..initial.len())
        .map(|k| {
            let t = cfg.replay.table(run.sharing.table_name(k), &cfg.network);
            Ok(Arc::new(Table::new(t, run.seed.wrapping_add(k as u64))?))
        })
        .collect::<Result<_>>()?;
    let actor = Actor::new(cfg.actor.clone(), &segment, 0, run.agents, initial.clone(), run.seed)?;
    let evaluator = Evaluator::new(cfg.eval.clone(), segment, run.agents, cfg.actor.max_vehicles_per_segment)?;
    let slot = Arc::new(ParameterSlot::new(initial));
    let shared = Arc::new(Shared::default());
    let (eval_tx, eval_rx) = mpsc::channel::<EvalEvent>();
    let mut metrics = MetricsWriter::create(&out.join("metrics.csv"))?;

    let start = Instant::now();
    let learner_thread = spawn_learner(learner, cfg, tables.clone(), slot.clone(), shared.clone())?;
    let actor_thread = spawn_actor(actor, run.insert_batch, tables.clone(), slot.clone(), shared.clone())?;
    let eval_thread = spawn_evaluator(evaluator, start, slot.clone(), shared.clone(), eval_tx)?;

    let limit = Duration::from_secs_f64(run.max_minutes * 60.0);
    let mut summary = Summary::new(cfg);
    let mut progress = Progress::default();
    let mut last_row = Instant::now();
    let stopped_by = loop {
        match eval_rx.recv_timeout(Duration::from_millis(200)) {
            Ok(ev) => {
                summary.record(&ev);
                metrics.row(&ev_row(&shared, &tables, start, Some(&ev)))?;
                last_row = Instant::now();
                progress.latest = Some(ev);
            }
            Err(mpsc::RecvTimeoutError::Timeout) => {}
            Err(mpsc::RecvTimeoutError::Disconnected) => {}
        }
        if last_row.elapsed() >= Duration::from_secs(1) {
            metrics.row(&ev_row(&shared, &tables, start, None))?;
            last_row = Instant::now();
        }
        progress.elapsed_s = start.elapsed().as_secs_f64();
        progress.learner_steps = shared.learner_steps.load(Ordering::Relaxed);
        progress.decisions = shared.decisions.load(Ordering::Relaxed);
        progress.replay_size = tables.iter().map(|t| t.size()).sum();
        on_progress(&progress);
        if shared.stopped() {
            break "error";
        }
        if run.stop_on_discrimination && summary.time_to_discrimination_s.is_some() {
            break "discriminated";
        }
        if !run.stop_on_discrimination && run.stop_on_convergence && summary.converged {
            break "converged";
        }
        if start.elapsed() >= limit {
            break "time_limit";
        }
    };

    shared.stop.store(true, Ordering::Release);
    for t in &tables {
        t.close();
    }
    let mut final_set = join(learner_thread, "learner")?;
    final_set.training = Some(cfg.training_info());
    join(actor_thread, "actor")?;
    join(eval_thread, "evaluator")?;
    if let Some(e) = shared.error.lock().unwrap_or_else(PoisonError::into_inner).clone() {
        return Err(anyhow!(e));
    }
    metrics.row(&ev_row(&shared, &tables, start, None))?;
    metrics.flush()?;
    std::fs::write(out.join("policy.safetensors"), final_set.to_bytes()?)?;
    summary.finish(stopped_by, start.elapsed().as_secs_f64(), &shared_totals(&shared));
    summary.write(&out.join("summary.json"))?;
    Ok(summary)
}

fn shared_totals(shared: &Shared) -> (u64, u64) {
    (shared.learner_steps.load(Ordering::Relaxed), shared.decisions.load(Ordering::Relaxed))
}

fn ev_row(shared: &Shared, tables: &[Arc<Table>], start: Instant, ev: Option<&EvalEvent>) -> crate::run::MetricsRow {
    let mut l = shared.losses.lock().unwrap_or_else(PoisonError::into_inner);
    let sums = std::mem::take(&mut *l);
    drop(l);
    let avg = |x: f64| (sums.n > 0).then(|| (x / sums.n as f64) as f32);
    crate::run::MetricsRow {
        wall_time_s: start.elapsed().as_secs_f64(),
        learner_step: shared.learner_steps.load(Ordering::Relaxed),
        decisions: shared.decisions.load(Ordering::Relaxed),
        replay_size: tables.iter().map(|t| t.size()).sum(),
        critic_loss: avg(sums.critic),
        actor_loss: avg(sums.actor),
        q_mean: avg(sums.q),
        eval: ev.cloned(),
    }
}

fn join<T>(h: JoinHandle<Result<T>>, who: &str) -> Result<T> {
    h.join().map_err(|_| anyhow!("the {who} thread panicked"))?
}

fn spawn_learner(
    mut learner: Learner,
    cfg: &Config,
    tables: Vec<Arc<Table>>,
    slot: Arc<ParameterSlot>,
    shared: Arc<Shared>,
) -> Result<JoinHandle<Result<PolicySet>>> {
    let (batch_size, publish_every, threads) =
        (cfg.learner.batch_size, cfg.run.publish_every_steps, cfg.learner.threads);
    let weighted = matches!(cfg.replay.sampler, genepi_replay::SamplerConfig::Prioritized { .. });
    Ok(std::thread::Builder::new().name("learner".into()).spawn(move || {
        let pool = rayon::ThreadPoolBuilder::new().num_threads(threads).build()?;
        pool.install(|| {
            let mut batch = SampledBatch::with_capacity(cfg_dims().0, cfg_dims().1, batch_size);
            let mut version = 0u64;
            let n = tables.len();
            let mut idle = 0usize;
            while !shared.stopped() {
                let k = learner.next_policy();
                // Wait for a whole batch on this table, briefly when others might be ready.
                let wait = if n == 1 || idle >= n { Duration::from_millis(20) } else { Duration::ZERO };
                match tables[k].try_sample_into(batch_size, &mut batch, wait) {
                    Ok(true) => idle = 0,
                    Ok(false) => {
                        idle += 1;
                        learner.skip_to((k + 1) % n);
                        continue;
                    }
                    Err(ReplayError::Closed(_)) => break,
                    Err(e) => {
                        shared.fail("learner", e);
                        break;
                    }
                }
                let weights = weighted.then_some(batch.weights.as_slice());
                let m = match learner.step(k, &batch.transitions, weights) {
                    Ok(m) => m,
                    Err(e) => {
                        shared.fail("learner", e);
                        break;
                    }
                };
                if weighted {
                    let prio: Vec<f64> = m.sample_loss.iter().map(|&l| l.max(1e-6) as f64).collect();
                    if let Err(e) = tables[k].update_priorities(&batch.keys, &prio) {
                        shared.fail("learner", e);
                        break;
                    }
                }
                let steps = learner.steps();
                shared.learner_steps.store(steps, Ordering::Relaxed);
                {
                    let mut l = shared.losses.lock().unwrap_or_else(PoisonError::into_inner);
                    l.critic += m.critic_loss as f64;
                    l.actor += m.actor_loss as f64;
                    l.q += m.q_mean as f64;
                    l.n += 1;
                }
                if steps.is_multiple_of(publish_every) {
                    version += 1;
                    let mut set = learner.policy_set()?;
                    set.version = version;
                    slot.publish(set);
                }
            }
            let mut set = learner.policy_set()?;
            set.version = version;
            Ok(set)
        })
    })?)
}

/// Observation and action floats of the road.
fn cfg_dims() -> (usize, usize) {
    (genepi_sim::OBS_DIM, 1)
}

fn spawn_actor(
    mut actor: Actor,
    insert_batch: usize,
    tables: Vec<Arc<Table>>,
    slot: Arc<ParameterSlot>,
    shared: Arc<Shared>,
) -> Result<JoinHandle<Result<()>>> {
    Ok(std::thread::Builder::new().name("actor".into()).spawn(move || {
        let n = tables.len();
        // Rows of each policy's pending batch already inserted.
        let mut sent = vec![0usize; n];
        let mut batches: Vec<Option<genepi_proto::Transitions>> = vec![None; n];
        let bound = 4 * insert_batch;
        // One thread for its tensor work: the learner owns the other core.
        let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build()?;
        let result = pool.install(|| -> Result<()> {
            while !shared.stopped() {
                let v = slot.version();
                if v != actor.policy().version {
                    actor.set_policy(slot.latest().as_ref().clone())?;
                }
                // Send what is ready; keep stepping while nothing waits beyond the bound.
                let mut blocked = false;
                for k in 0..n {
                    if batches[k].is_none() && actor.pending(k).len() >= insert_batch {
                        batches[k] = Some(actor.take_pending(k));
                        sent[k] = 0;
                    }
                    if let Some(b) = &batches[k] {
                        let over = b.len() - sent[k] + actor.pending(k).len() > bound;
                        let wait = if over { Duration::from_millis(5) } else { Duration::ZERO };
                        sent[k] = match tables[k].insert_some(b, sent[k], wait) {
                            Ok(s) => s,
                            Err(ReplayError::Closed(_)) => return Ok(()),
                            Err(e) => return Err(e.into()),
                        };
                        if sent[k] == b.len() {
                            batches[k] = None;
                        } else if over {
                            blocked = true;
                        }
                    }
                }
                if blocked {
                    continue;
                }
                let made = actor.step()?;
                shared.decisions.fetch_add(made as u64, Ordering::Relaxed);
                actor.take_episodes();
            }
            Ok(())
        });
        if let Err(e) = &result {
            shared.fail("actor", e);
        }
        result
    })?)
}

fn spawn_evaluator(
    evaluator: Evaluator,
    start: Instant,
    slot: Arc<ParameterSlot>,
    shared: Arc<Shared>,
    tx: mpsc::Sender<EvalEvent>,
) -> Result<JoinHandle<Result<()>>> {
    Ok(std::thread::Builder::new().name("evaluator".into()).spawn(move || {
        let every = Duration::from_secs_f64(evaluator.config().every_s);
        let mut converged = false;
        let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build()?;
        let result = pool.install(|| -> Result<()> {
            let mut next = Instant::now();
            while !shared.stopped() {
                if Instant::now() < next {
                    std::thread::sleep(Duration::from_millis(20).min(next - Instant::now()));
                    continue;
                }
                let policy = slot.latest();
                let round = evaluator.round(&policy)?;
                converged |= round.passed;
                let discrimination = if converged && evaluator.config().discrimination {
                    Some(evaluator.discrimination(&policy)?)
                } else {
                    None
                };
                let ev = EvalEvent {
                    wall_s: start.elapsed().as_secs_f64(),
                    version: policy.version,
                    learner_step: policy.learner_step,
                    round,
                    discrimination,
                };
                if tx.send(ev).is_err() {
                    break;
                }
                next = Instant::now() + every;
            }
            Ok(())
        });
        if let Err(e) = &result {
            shared.fail("evaluator", e);
        }
        result
    })?)
}

/// Trains for `steps` learner steps with the actor and the learner taking turns on the calling thread:
/// bit-for-bit reproducible from the seed (the threaded [`train`] is not, since its interleaving
/// depends on timing). The rate limiter still sets how many transitions each step waits for. Returns
/// the final policy set.
pub fn lockstep(cfg: &Config, steps: u64) -> Result<PolicySet> {
    cfg.validate_training()?;
    let run = &cfg.run;
    let segment = cfg.segment();
    let mut learner = Learner::new(cfg.learner.clone(), cfg.network.clone(), run.sharing, run.agents, run.seed)?;
    let initial = learner.policy_set()?;
    let tables: Vec<Table> = (0..initial.len())
        .map(|k| {
            Ok(Table::new(cfg.replay.table(run.sharing.table_name(k), &cfg.network), run.seed.wrapping_add(k as u64))?)
        })
        .collect::<Result<_>>()?;
    let mut actor = Actor::new(cfg.actor.clone(), &segment, 0, run.agents, initial, run.seed)?;
    let (od, ad) = cfg_dims();
    let mut batch = SampledBatch::with_capacity(od, ad, cfg.learner.batch_size);
    let weighted = matches!(cfg.replay.sampler, genepi_replay::SamplerConfig::Prioritized { .. });
    let mut version = 0;
    let mut leftovers: Vec<Option<(genepi_proto::Transitions, usize)>> = vec![None; tables.len()];
    while learner.steps() < steps {
        let k = learner.next_policy();
        while !tables[k].try_sample_into(cfg.learner.batch_size, &mut batch, Duration::ZERO)? {
            actor.step()?;
            for (j, table) in tables.iter().enumerate() {
                let (b, from) = match leftovers[j].take() {
                    Some(l) => l,
                    None if !actor.pending(j).is_empty() => (actor.take_pending(j), 0),
                    None => continue,
                };
                let next = table.insert_some(&b, from, Duration::ZERO)?;
                if next < b.len() {
                    leftovers[j] = Some((b, next));
                }
            }
        }
        let m = learner.step(k, &batch.transitions, weighted.then_some(batch.weights.as_slice()))?;
        if weighted {
            let prio: Vec<f64> = m.sample_loss.iter().map(|&l| l.max(1e-6) as f64).collect();
            tables[k].update_priorities(&batch.keys, &prio)?;
        }
        if learner.steps().is_multiple_of(run.publish_every_steps) {
            version += 1;
            let mut set = learner.policy_set()?;
            set.version = version;
            actor.set_policy(set)?;
        }
    }
    let mut set = learner.policy_set()?;
    set.version = version;
    set.training = Some(cfg.training_info());
    Ok(set)
}
