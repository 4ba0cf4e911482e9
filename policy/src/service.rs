//! The `Policy` gRPC service: "what acceleration would this driver choose?"
//!
//! `Act` turns each physical `DriverState` into the simulator's observation with the one shared
//! function ([`genepi_sim::observe`], in the policy's layout), answers every driver of a request with one
//! forward pass, and caps the answers with the safety envelope when the policy drives with it.
//! The served policy sits behind a `watch` channel: a live learner publishes new versions into it, a
//! `genepi serve` process holds a fixed one.

use crate::{PolicySet, TrainingInfo};
use genepi_proto::access::ServerOptions;
use genepi_proto::grpc::{Incoming, MAX_MESSAGE_BYTES, health_reporter, reflection, serve_router};
use genepi_proto::pb;
use genepi_proto::pb::policy_server::PolicyServer;
use genepi_sim::{DriverState, LEADERS, Layout, Leader, OBS_DIM, ZONES};
use std::future::Future;
use std::sync::Arc;
use std::sync::atomic::Ordering;
use tokio::sync::watch;
use tonic::{Request, Response, Status};

/// Most drivers one `Act` call may carry.
pub const MAX_DRIVERS_PER_REQUEST: usize = 10_000;

/// Road figures assumed when a policy file does not say what it was trained on: the default road's
/// (docs/ROAD.md), observation layout 2 and no envelope (what such files were trained with).
pub fn default_training() -> TrainingInfo {
    TrainingInfo::of_road(
        "default",
        &genepi_sim::RoadConfig::default(),
        genepi_sim::Layout::PaperFloor,
        genepi_sim::SafetyConfig::default(),
    )
}

/// The service over the latest policy set.
#[derive(Debug, Clone)]
pub struct PolicyService {
    current: watch::Receiver<Arc<PolicySet>>,
    stats: Arc<PolicyStats>,
}

/// What the policy service answered.
#[derive(Debug, Default)]
pub struct PolicyStats {
    /// `Act` calls.
    pub requests: std::sync::atomic::AtomicU64,
    /// Drivers answered.
    pub drivers: std::sync::atomic::AtomicU64,
    /// `Act` calls refused (bad input).
    pub refused: std::sync::atomic::AtomicU64,
    /// Answers the safety envelope lowered.
    pub enveloped: std::sync::atomic::AtomicU64,
}

/// Checks that `set` can drive the road: the observation and action sizes of its networks, and, for a
/// server that promises one observation layout (`layout`), that the set reads that layout.
pub fn check_servable(set: &PolicySet, layout: Option<Layout>) -> crate::Result<()> {
    let n = set.config();
    if n.observation_dim != OBS_DIM || n.action_dim != 1 {
        return Err(crate::Error::NotServable(format!(
            "the networks take {} observation floats and give {} actions; the road's observation has {OBS_DIM} floats and 1 action",
            n.observation_dim, n.action_dim
        )));
    }
    if let Some(want) = layout
        && set.layout() != want
    {
        return Err(crate::Error::NotServable(format!(
            "the policy reads observation layout {}, and this server serves layout {want} (docs/ROAD.md, \"Observation\")",
            set.layout()
        )));
    }
    Ok(())
}

fn bad(i: usize, field: &str, problem: String) -> Status {
    Status::invalid_argument(format!("drivers[{i}].{field}: {problem}"))
}

/// The simulator's driver state of wire driver `i`, every field checked ([`DriverState::check`]: the one
/// rule of the simulator, shared with the Python extension); a request without a speed limit takes the
/// server's road's `speed_limit`.
pub fn driver_state(i: usize, d: &pb::DriverState, speed_limit: f32) -> Result<DriverState, Status> {
    if d.zone_speeds.len() > ZONES {
        return Err(bad(i, "zone_speeds", format!("has {} zones; the policy observes {ZONES}", d.zone_speeds.len())));
    }
    let mut zone_speeds = [None; ZONES];
    for (k, &z) in d.zone_speeds.iter().enumerate() {
        zone_speeds[k] = Some(z);
    }
    let mut leaders = [None; LEADERS];
    for (k, l) in d.leaders.iter().take(LEADERS).enumerate() {
        leaders[k] = Some(Leader { gap: l.gap, speed: l.speed });
    }
    let state = DriverState {
        speed: d.speed,
        desired_speed: d.desired_speed,
        risk_threshold: d.risk_threshold,
        zone_speeds,
        leaders,
        speed_limit: d.speed_limit.unwrap_or(speed_limit),
    };
    state.check().map_err(|e| bad(i, &e.field, e.problem))?;
    Ok(state)
}

/// The wire form of a simulator driver state (zones as the speed limit when empty).
pub fn driver_state_to_proto(d: &DriverState) -> pb::DriverState {
    pb::DriverState {
        speed: d.speed,
        desired_speed: d.desired_speed,
        risk_threshold: d.risk_threshold,
        zone_speeds: d.zone_speeds.iter().map(|z| z.unwrap_or(d.speed_limit)).collect(),
        leaders: d.leaders.iter().map_while(|l| l.map(|l| pb::Leader { gap: l.gap, speed: l.speed })).collect(),
        speed_limit: Some(d.speed_limit),
    }
}

impl PolicyService {
    /// A service that always answers with the latest set in `current`.
    pub fn new(current: watch::Receiver<Arc<PolicySet>>) -> Self {
        Self { current, stats: Arc::default() }
    }

    /// Its live counters.
    pub fn stats(&self) -> Arc<PolicyStats> {
        self.stats.clone()
    }

    /// A service over one fixed set.
    pub fn fixed(set: PolicySet) -> Self {
        // A receiver keeps the last value after its sender is gone.
        let (_, rx) = watch::channel(Arc::new(set));
        Self::new(rx)
    }

    /// Accelerations (m/s²) of `drivers` under the current policy, and its version.
    pub fn act(&self, drivers: &[pb::DriverState]) -> Result<(Vec<f32>, u64), Status> {
        let set = self.current.borrow().clone();
        let info = set.training.clone().unwrap_or_else(default_training);
        let n = drivers.len();
        if n > MAX_DRIVERS_PER_REQUEST {
            return Err(Status::invalid_argument(format!(
                "drivers: {n} drivers, at most {MAX_DRIVERS_PER_REQUEST} per request"
            )));
        }
        if n == 0 {
            return Ok((Vec::new(), set.version));
        }
        let states = drivers
            .iter()
            .enumerate()
            .map(|(i, d)| driver_state(i, d, info.speed_limit))
            .collect::<Result<Vec<_>, _>>()?;
        let ids = vec![0u32; n];
        let mut u = vec![0.0f32; n];
        let mut obs = Vec::with_capacity(n * OBS_DIM);
        let capped = set.act_states(&states, &ids, &mut u, &mut obs).map_err(|e| Status::internal(e.to_string()))?;
        self.stats.enveloped.fetch_add(capped as u64, Ordering::Relaxed);
        // Never answer a number a vehicle cannot apply.
        if let Some(k) = u.iter().position(|a| !a.is_finite()) {
            return Err(Status::internal(format!("the policy gave a non-finite action for drivers[{k}]")));
        }
        Ok((u.into_iter().map(|u| u * info.max_acceleration).collect(), set.version))
    }
}

#[tonic::async_trait]
impl pb::policy_server::Policy for PolicyService {
    async fn act(&self, request: Request<pb::ActRequest>) -> Result<Response<pb::ActResponse>, Status> {
        let drivers = request.into_inner().drivers;
        let answer = PolicyService::act(self, &drivers);
        let s = &self.stats;
        s.requests.fetch_add(1, Ordering::Relaxed);
        match &answer {
            Ok(_) => s.drivers.fetch_add(drivers.len() as u64, Ordering::Relaxed),
            Err(_) => s.refused.fetch_add(1, Ordering::Relaxed),
        };
        let (acceleration, policy_version) = answer?;
        Ok(Response::new(pb::ActResponse { acceleration, policy_version }))
    }

    async fn describe(&self, _request: Request<pb::DescribeRequest>) -> Result<Response<pb::DescribeResponse>, Status> {
        let set = self.current.borrow().clone();
        let info = set.training.clone().unwrap_or_else(default_training);
        let envelope = set.envelope();
        Ok(Response::new(pb::DescribeResponse {
            observation: set
                .layout()
                .features()
                .iter()
                .enumerate()
                .map(|(i, (name, scaling))| pb::ObservationFeature {
                    index: i as u32,
                    name: (*name).into(),
                    scaling: (*scaling).into(),
                })
                .collect(),
            speed_limit: info.speed_limit,
            policy_version: set.version,
            training_scenario: info.scenario,
            max_acceleration: info.max_acceleration,
            decision_interval_s: info.decision_interval_s,
            max_drivers_per_request: MAX_DRIVERS_PER_REQUEST as u32,
            sharing: set.sharing().to_string(),
            observation_layout: set.layout().number(),
            safety_envelope: envelope.is_some(),
            envelope_leader_deceleration_mps2: envelope.map_or(0.0, |e| e.leader_deceleration),
            envelope_standstill_margin_m: envelope.map_or(0.0, |e| e.margin_m),
        }))
    }
}

/// Serves `service` with health and reflection on `incoming` until `shutdown` resolves.
pub async fn serve(
    service: PolicyService,
    opts: &ServerOptions,
    incoming: impl Into<Incoming>,
    shutdown: impl Future<Output = ()> + Send,
) -> Result<(), String> {
    let (health, health_service) = health_reporter();
    health.set_serving::<PolicyServer<PolicyService>>().await;
    let reflection = reflection(&["genepi.v1.Policy"]).map_err(|e| e.to_string())?;
    let router =
        opts.builder()?.add_service(health_service).add_service(reflection.0).add_service(reflection.1).add_service(
            PolicyServer::new(service)
                .max_decoding_message_size(MAX_MESSAGE_BYTES)
                .max_encoding_message_size(MAX_MESSAGE_BYTES),
        );
    serve_router(router, incoming.into(), shutdown).await.map_err(|e| e.to_string())
}
