//! The run configuration: one TOML file whose sections are the typed configs of each part.
//!
//! ```toml
//! [run]
//! agents = 10
//! sharing = "shared"
//! [road]
//! length_m = 2000.0
//! [motivation]
//! risk_threshold = { kind = "uniform", low = 1.0, high = 2.0 }
//! [learner]
//! batch_size = 64
//! [replay]
//! capacity = 50000
//! ```
//! Every section and field is optional (defaults of docs/ROAD.md and docs/ALGORITHM.md); unknown names are refused.
//! `[run] profile` (or `--profile`) picks the defaults the file's fields override: `default`, the qualified
//! driver (observation layout 3, the monotone actor, training events, the collision penalty), or `paper`,
//! the paper's setup (layout 2, the D2RL actor, the −1 collision reward, no events, no envelope: Table 2).
//! Command-line flags override the file.

use crate::error::{Error, Result};
use genepi_actor::ActorConfig;
use genepi_learner::LearnerConfig;
use genepi_policy::{NetworkConfig, Sharing};
use genepi_qualify::{DriveTestConfig, EvalConfig};
use genepi_replay::{RateLimiterConfig, SamplerConfig, TableConfig};
use genepi_sim::{
    EpisodeConfig, EventsConfig, Idm, Layout, MotivationConfig, ObservationConfig, RewardConfig, RoadConfig,
    SafetyConfig, SegmentConfig, TrafficConfig,
};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Which defaults a run starts from (see the module's docs).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Profile {
    /// The qualified driver: observation layout 3, the monotone actor, training events, the collision
    /// penalty, stop at qualification.
    #[default]
    Default,
    /// The paper's setup, to reproduce Table 2: observation layout 2, the unconstrained D2RL actor and
    /// its critic support [−7, 7], the −1 collision reward, no training events, no envelope, stop at
    /// convergence.
    Paper,
}

impl std::str::FromStr for Profile {
    type Err = String;

    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "default" => Ok(Profile::Default),
            "paper" => Ok(Profile::Paper),
            _ => Err(format!("unknown profile {s:?} (expected default or paper)")),
        }
    }
}

impl std::fmt::Display for Profile {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

impl Profile {
    /// Its name in files and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Profile::Default => "default",
            Profile::Paper => "paper",
        }
    }
}

/// What a training run is: how many agents, how they share, its seed and its limits.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RunConfig {
    /// The defaults this config starts from (`default` or `paper`).
    pub profile: Profile,
    /// Learning agents.
    pub agents: usize,
    /// `shared` (one policy, GENEPI) or `individual` (one per agent, the paper's baseline).
    pub sharing: Sharing,
    /// Seed of every draw: networks, roads, noise, sampling.
    pub seed: u64,
    /// Wall-clock limit, minutes.
    pub max_minutes: f64,
    /// End the run at the first passing evaluation round.
    pub stop_on_convergence: bool,
    /// End the run when the policy also discriminates (instead of at convergence).
    pub stop_on_discrimination: bool,
    /// End the run when the policy qualifies: converged, discriminates and passes the driving test
    /// (docs/ROAD.md). Takes precedence over the two above; the default, so that the policy a run leaves is
    /// one that can be trusted.
    pub stop_on_qualification: bool,
    /// The learner publishes its actors' weights every this many steps.
    pub publish_every_steps: u64,
    /// Transitions an actor gathers per policy before inserting them into replay.
    pub insert_batch: usize,
    /// Replay shards (capacity and minimum size split evenly).
    pub shards: usize,
    /// Actors (agents split evenly).
    pub actors: usize,
    /// Memory the run may plan for, MiB: replay full, the policies with their optimiser state, and the
    /// agents' simulation and N-step buffers must fit, or the run refuses to start (`--memory-budget-mib`).
    pub memory_budget_mib: u64,
}

impl Default for RunConfig {
    fn default() -> Self {
        Self {
            profile: Profile::Default,
            agents: 10,
            sharing: Sharing::Shared,
            seed: 1,
            max_minutes: 10.0,
            stop_on_convergence: true,
            stop_on_discrimination: false,
            stop_on_qualification: true,
            publish_every_steps: 10,
            insert_batch: genepi_actor::role::DEFAULT_INSERT_BATCH,
            shards: 1,
            actors: 1,
            memory_budget_mib: genepi_replay::server::DEFAULT_MEMORY_BUDGET_MIB,
        }
    }
}

/// Replay settings of a run; each table gets them (one table for `shared`, one per agent for
/// `individual`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ReplayConfig {
    /// Transitions per table (paper: 5·10⁴).
    pub capacity: usize,
    /// How items are drawn.
    pub sampler: SamplerConfig,
    /// Remove an item once sampled this many times.
    pub max_times_sampled: Option<u32>,
    /// Minimum size and samples-per-insert ratio.
    pub rate_limiter: RateLimiterConfig,
}

impl Default for ReplayConfig {
    fn default() -> Self {
        let t = TableConfig::default();
        Self {
            capacity: t.capacity,
            sampler: t.sampler,
            max_times_sampled: t.max_times_sampled,
            rate_limiter: t.rate_limiter,
        }
    }
}

impl ReplayConfig {
    /// The table config for table `name` of the road's dimensions.
    pub fn table(&self, name: String, net: &NetworkConfig) -> TableConfig {
        TableConfig {
            name,
            capacity: self.capacity,
            observation_dim: net.observation_dim,
            action_dim: net.action_dim,
            sampler: self.sampler.clone(),
            max_times_sampled: self.max_times_sampled,
            rate_limiter: self.rate_limiter.clone(),
        }
    }
}

/// Everything a run reads from its TOML file.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct Config {
    /// Agents, sharing, seed, limits.
    pub run: RunConfig,
    /// Geometry and kinematics.
    pub road: RoadConfig,
    /// Episode ends.
    pub episode: EpisodeConfig,
    /// Vehicles and entry (`vehicles` is set from the run's agents).
    pub traffic: TrafficConfig,
    /// Intrinsic motivations.
    pub motivation: MotivationConfig,
    /// The collision penalty (docs/ROAD.md, "Risk and reward").
    pub reward: RewardConfig,
    /// The observation layout.
    pub observation: ObservationConfig,
    /// The safety envelope of the policy's actions (docs/DRIVING.md).
    pub safety: SafetyConfig,
    /// The IDM reference driver.
    pub idm: Idm,
    /// Network shapes.
    pub network: NetworkConfig,
    /// The D4PG learner.
    pub learner: LearnerConfig,
    /// Replay tables.
    pub replay: ReplayConfig,
    /// Acting.
    pub actor: ActorConfig,
    /// Evaluation rounds.
    pub eval: EvalConfig,
    /// The driving test behind qualification (`genepi drive-test`, the evaluator).
    pub drive_test: DriveTestConfig,
}

/// `over`'s values on top of `base`, table by table.
fn merge(base: &mut toml::Table, over: toml::Table) {
    for (k, v) in over {
        match (base.get_mut(&k), v) {
            (Some(toml::Value::Table(b)), toml::Value::Table(o)) => merge(b, o),
            (_, v) => {
                base.insert(k, v);
            }
        }
    }
}

impl Config {
    /// The defaults of `profile`.
    pub fn of_profile(profile: Profile) -> Self {
        let mut c = Self::default();
        c.run.profile = profile;
        if profile == Profile::Paper {
            c.observation.layout = Layout::PaperFloor;
            c.network.monotone_inputs = Vec::new();
            c.network.v_min = -7.0;
            c.reward = RewardConfig::paper();
            c.traffic.events = EventsConfig::off();
            c.safety.envelope = false;
            c.run.stop_on_qualification = false;
        }
        c
    }

    /// Parses TOML text (not yet validated): the file's fields over the defaults of its profile, or of
    /// `profile` when given (which then replaces the file's `run.profile`).
    pub fn from_toml(text: &str, profile: Option<Profile>) -> Result<Self> {
        let text_error = |e: &dyn std::fmt::Display| Error::ConfigText { path: None, problem: e.to_string() };
        let mut table: toml::Table = toml::from_str(text).map_err(|e| text_error(&e))?;
        let named = match table.get("run").and_then(|r| r.get("profile")) {
            Some(v) => Some(
                v.clone()
                    .try_into::<Profile>()
                    .map_err(|_| Error::config("run.profile", format!("{v}: expected \"default\" or \"paper\"")))?,
            ),
            None => None,
        };
        let profile = profile.or(named).unwrap_or_default();
        if let Some(toml::Value::Table(run)) = table.get_mut("run") {
            run.remove("profile");
        }
        let mut base = toml::Table::try_from(Self::of_profile(profile)).map_err(|e| text_error(&e))?;
        merge(&mut base, table);
        base.try_into().map_err(|e| text_error(&e))
    }

    /// Reads and parses a TOML file (not yet validated; see [`Config::from_toml`]).
    pub fn load(path: &Path, profile: Option<Profile>) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(Error::io("reading config", path))?;
        Self::from_toml(&text, profile).map_err(|e| match e {
            Error::ConfigText { problem, .. } => Error::ConfigText { path: Some(path.to_path_buf()), problem },
            e => e,
        })
    }

    /// The file's config, or the profile's defaults without a file.
    pub fn load_or_default(path: Option<&Path>, profile: Option<Profile>) -> Result<Self> {
        match path {
            Some(p) => Self::load(p, profile),
            None => Ok(Self::of_profile(profile.unwrap_or_default())),
        }
    }

    /// The segment the road sections describe.
    pub fn segment(&self) -> SegmentConfig {
        SegmentConfig {
            road: self.road.clone(),
            episode: self.episode.clone(),
            traffic: self.traffic.clone(),
            motivation: self.motivation.clone(),
            reward: self.reward.clone(),
            observation: self.observation,
        }
    }

    /// What a policy trained with this config was trained on (saved with its weights).
    pub fn training_info(&self) -> genepi_policy::TrainingInfo {
        genepi_policy::TrainingInfo::of_road("default", &self.road, self.observation.layout, self.safety.clone())
    }

    /// Checks every section of a training run before anything starts.
    pub fn validate_training(&self) -> Result<()> {
        let r = &self.run;
        if r.agents == 0 {
            return Err(Error::config("run.agents", "must be at least 1"));
        }
        if !(r.max_minutes.is_finite() && r.max_minutes > 0.0) {
            return Err(Error::config("run.max_minutes", format!("{} must be a positive number", r.max_minutes)));
        }
        if r.publish_every_steps == 0 {
            return Err(Error::config("run.publish_every_steps", "must be at least 1"));
        }
        if r.insert_batch == 0 {
            return Err(Error::config("run.insert_batch", "must be at least 1"));
        }
        if r.shards == 0 {
            return Err(Error::config("run.shards", "must be at least 1"));
        }
        if r.actors == 0 || r.actors > r.agents {
            return Err(Error::config(
                "run.actors",
                format!("{} must be between 1 and the {} agents", r.actors, r.agents),
            ));
        }
        let mut seg = self.segment();
        seg.traffic.vehicles = r.agents.min(self.actor.max_vehicles_per_segment);
        seg.validate()?;
        self.network.validate()?;
        if self.network.observation_dim != genepi_sim::OBS_DIM || self.network.action_dim != 1 {
            return Err(Error::config(
                "network.observation_dim/action_dim",
                format!("the road has {} observation floats and 1 action", genepi_sim::OBS_DIM),
            ));
        }
        let signs = &self.network.monotone_inputs;
        let layout = self.observation.layout;
        if !signs.is_empty() {
            match layout.monotone_signs() {
                Some(want) if signs.iter().zip(want).all(|(&s, w)| s == 0 || s == w) => {}
                Some(want) => {
                    return Err(Error::config(
                        "network.monotone_inputs",
                        format!(
                            "{signs:?} must give each feature observation layout {layout}'s sign {want:?} or 0 (free), \
                             or be [] for the unconstrained D2RL actor"
                        ),
                    ));
                }
                None => {
                    return Err(Error::config(
                        "network.monotone_inputs",
                        format!(
                            "observation layout {layout} has features that are not monotone in the gap (docs/ROAD.md); \
                             a monotone actor needs layout 3 ([observation] layout = 3), or set \
                             network.monotone_inputs = [] for the unconstrained D2RL actor"
                        ),
                    ));
                }
            }
        }
        self.safety.validate("safety")?;
        let worst = self.reward.collision_penalty;
        if self.network.v_min > -worst {
            return Err(Error::config(
                "network.v_min",
                format!(
                    "{} cannot hold the collision penalty of {worst} (reward.collision_penalty); the critic's support \
                     must reach below it",
                    self.network.v_min
                ),
            ));
        }
        self.learner.validate()?;
        self.actor.validate()?;
        self.eval.validate()?;
        self.drive_test.validate()?;
        self.replay.table(r.sharing.table_name(0), &self.network).validate()?;
        let needed = self.memory_bytes();
        let budget = r.memory_budget_mib.saturating_mul(1 << 20);
        if needed > budget {
            return Err(Error::config(
                "run.agents",
                format!(
                    "{} agents with replay capacity {} need about {} MiB ({needed} bytes), above \
                 the memory budget of {} MiB (--memory-budget-mib / run.memory_budget_mib): use fewer agents or a \
                 smaller replay.capacity, or raise the budget",
                    r.agents,
                    self.replay.capacity,
                    needed.div_ceil(1 << 20),
                    r.memory_budget_mib
                ),
            ));
        }
        Ok(())
    }

    /// Bytes a run plans for: every replay table full, every policy's networks with their targets and
    /// Adam moments, and per agent its vehicle, N-step buffer and share of the batched forward pass.
    pub fn memory_bytes(&self) -> u64 {
        let r = &self.run;
        let tables = match r.sharing {
            Sharing::Shared => 1,
            Sharing::Individual => r.agents as u64,
        };
        let table = self.replay.table(r.sharing.table_name(0), &self.network).memory_bytes();
        let params = (self.network.actor_parameters() + self.network.critic_parameters()) as u64;
        // Online, target, two Adam moments, one gradient; f32.
        let policy = params * 5 * 4;
        let obs = self.network.observation_dim as u64;
        let net = &self.network;
        // Vehicle and metrics state, the N-step buffer, and the batched forward pass over every agent
        // (activations and their copies, layer by layer).
        let forward = 4 * (net.hidden + net.observation_dim) as u64 * (net.layers as u64 + 1) * 2;
        let per_agent = 1024 + 4 * (obs + 4) * (self.actor.n_step as u64 + 2) + forward;
        (tables * (table + policy)).saturating_add(r.agents as u64 * per_agent)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sections_are_optional_and_unknown_names_refused() {
        let c: Config =
            toml::from_str("[traffic]\nvehicles = 30\n[run]\nagents = 3\nsharing = \"individual\"\n").unwrap();
        assert_eq!(c.segment().traffic.vehicles, 30);
        assert_eq!(c.run.agents, 3);
        assert_eq!(c.run.sharing, Sharing::Individual);
        assert_eq!(c.road, RoadConfig::default());
        assert!(toml::from_str::<Config>("[trafic]\nvehicles = 30\n").is_err());
        let text = toml::to_string(&Config::default()).unwrap();
        assert_eq!(toml::from_str::<Config>(&text).unwrap(), Config::default());
        Config::default().validate_training().unwrap();
    }

    #[test]
    fn profiles_set_defaults_that_the_file_overrides() {
        let d = Config::from_toml("", None).unwrap();
        assert_eq!(d, Config::default());
        assert_eq!((d.observation.layout, d.safety.envelope, d.network.monotone()), (Layout::Monotone, true, true));
        let p = Config::from_toml("[run]\nprofile = \"paper\"\nagents = 4\n[safety]\nenvelope = true\n", None).unwrap();
        assert_eq!((p.run.profile, p.run.agents, p.observation.layout), (Profile::Paper, 4, Layout::PaperFloor));
        assert!(p.safety.envelope, "the file's field wins over the profile's default");
        assert!(!p.network.monotone() && p.reward == RewardConfig::paper() && p.network.v_min == -7.0);
        // The flag wins over the file's profile, and the file's other fields still apply.
        let f = Config::from_toml("[run]\nprofile = \"paper\"\nagents = 4\n", Some(Profile::Default)).unwrap();
        assert_eq!((f.run.profile, f.run.agents, f.observation.layout), (Profile::Default, 4, Layout::Monotone));
        let e = Config::from_toml("[run]\nprofile = \"papr\"\n", None).unwrap_err();
        assert!(format!("{e:#}").contains("run.profile"), "{e:#}");
        assert!(Config::from_toml("[observation]\nlayout = 7\n", None).is_err());
        // A run config written out reads back as itself, whatever its profile.
        for profile in [Profile::Default, Profile::Paper] {
            let c = Config::of_profile(profile);
            assert_eq!(Config::from_toml(&toml::to_string(&c).unwrap(), None).unwrap(), c);
            c.validate_training().unwrap();
        }
    }

    /// The paper profile's road and observation are today's `paper` scenario, bit for bit: exactly the
    /// segment config whose trajectories `genepi-sim`'s `the_paper_road_is_unchanged` fingerprints.
    #[test]
    fn the_paper_profile_drives_the_paper_road() {
        let mut c = Config::of_profile(Profile::Paper);
        c.run.agents = 12;
        let mut seg = c.segment();
        seg.traffic.vehicles = 12;
        let mut want = SegmentConfig::paper(12);
        want.reward = RewardConfig::paper();
        want.observation.layout = Layout::PaperFloor;
        assert_eq!(seg, want);
        assert!(!c.safety.envelope && c.network.monotone_inputs.is_empty());
    }

    #[test]
    fn a_monotone_actor_needs_layout_3_and_its_signs() {
        let mut c = Config::default();
        c.observation.layout = Layout::PaperFloor;
        let e = c.validate_training().unwrap_err().to_string();
        assert!(e.contains("network.monotone_inputs") && e.contains("layout 2"), "{e}");
        let mut c = Config::default();
        c.network.monotone_inputs[5] = 1; // proximity must lower the acceleration
        assert!(c.validate_training().unwrap_err().to_string().contains("network.monotone_inputs"));
        let mut c = Config::default();
        c.network.monotone_inputs = Layout::Monotone.monotone_signs().unwrap().to_vec(); // motivations constrained too
        c.validate_training().unwrap();
        c.safety.standstill_margin_m = -1.0;
        assert!(c.validate_training().unwrap_err().to_string().contains("safety.standstill_margin_m"));
    }

    #[test]
    fn training_validation_names_the_field() {
        let mut c = Config::default();
        c.run.agents = 0;
        assert!(c.validate_training().unwrap_err().to_string().contains("run.agents"));
        let mut c = Config::default();
        c.learner.batch_size = 0;
        assert!(c.validate_training().unwrap_err().to_string().contains("batch_size"));
        let mut c = Config::default();
        c.replay.rate_limiter.error_buffer = 1.0;
        assert!(c.validate_training().unwrap_err().to_string().contains("error_buffer"));
    }

    #[test]
    fn a_run_that_cannot_fit_its_memory_budget_is_refused_before_it_starts() {
        let mut c = Config::default();
        c.run.agents = 1_000_000;
        let e = c.validate_training().unwrap_err().to_string();
        assert!(e.contains("run.agents") && e.contains("--memory-budget-mib") && e.contains("MiB"), "{e}");
        let mut c = Config::default();
        (c.run.agents, c.run.sharing) = (2000, Sharing::Individual);
        assert!(c.validate_training().unwrap_err().to_string().contains("budget"), "2,000 policies and tables");
        c.run.memory_budget_mib = 1 << 30;
        c.validate_training().unwrap();
        // The default run stays far inside the default budget.
        assert!(Config::default().memory_bytes() < 256 << 20);
    }
}
