//! Parameters from the learner: the first snapshot a role waits for, the stream it follows after, and
//! the [`ParameterSlot`] that hands the newest set to the driving thread.

use crate::error::{Error, Result};
use genepi_policy::PolicySet;
use genepi_proto::Backoff;
use genepi_proto::access::{AuthChannel, Peer};
use genepi_proto::grpc::MAX_MESSAGE_BYTES;
use genepi_proto::pb;
use genepi_proto::pb::learner_client::LearnerClient;
use std::future::Future;
use std::pin::Pin;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex, PoisonError};
use tokio::sync::watch;

/// The newest policy set received; readers never see a backlog, only the latest.
#[derive(Debug)]
pub struct ParameterSlot {
    latest: Mutex<Arc<PolicySet>>,
    version: AtomicU64,
}

impl ParameterSlot {
    /// A slot holding `initial`.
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

/// A learner client over `peer`, with genepi's message limits.
pub(crate) fn learner_client(peer: &Peer) -> LearnerClient<AuthChannel> {
    LearnerClient::new(peer.auth_channel())
        .max_decoding_message_size(MAX_MESSAGE_BYTES)
        .max_encoding_message_size(MAX_MESSAGE_BYTES)
}

/// A refusal of the client's credentials: retrying cannot help.
fn refused(s: &tonic::Status) -> bool {
    matches!(s.code(), tonic::Code::Unauthenticated | tonic::Code::PermissionDenied)
}

/// Parameters decode onto the CPU: actors and evaluators act there.
fn device() -> candle_core::Device {
    candle_core::Device::Cpu
}

/// Waits for the first parameter snapshot from the learner, retrying with backoff; `None` if `stop`
/// turns true first. A refusal of the credentials ends it with [`Error::Refused`].
pub async fn first_parameters(
    channel: Peer,
    subscriber: &str,
    stop: &mut tokio::sync::watch::Receiver<bool>,
) -> Result<Option<PolicySet>> {
    let mut backoff = Backoff::default();
    loop {
        let mut c = learner_client(&channel);
        let req = pb::ParametersRequest { subscriber: subscriber.into(), min_version: 0 };
        let got = async {
            let mut s = c.parameters(req).await?.into_inner();
            s.message().await
        };
        tokio::select! {
            r = got => match r {
                Ok(Some(snap)) => {
                    let set = PolicySet::from_bytes(&snap.weights, &device())?;
                    return Ok(Some(set));
                }
                Ok(None) => tracing::debug!(%subscriber, "parameter stream ended before a snapshot"),
                Err(e) if refused(&e) => {
                    return Err(Error::Refused { peer: "learner".into(), message: e.message().into() });
                }
                Err(e) => tracing::debug!(%subscriber, error = %e.message(), "waiting for the learner"),
            },
            _ = stop.wait_for(|s| *s) => return Ok(None),
        }
        let wait = backoff.next_wait();
        tokio::select! {
            _ = tokio::time::sleep(wait) => {}
            _ = stop.wait_for(|s| *s) => return Ok(None),
        }
    }
}

/// Follows the parameter stream into `slot` until `stop`, reconnecting with backoff; a slow reader
/// gets the newest version, never a backlog.
///
/// Each new stream starts with the learner's current set. One learner life only ever moves its version
/// forward, so a lower version there means a new life resumed from a checkpoint older than the set in
/// `slot` (the steps after that checkpoint died with the old life): it is taken at once, so that no role
/// acts on, or an evaluator judges, weights that no longer exist under a version number the new life
/// gives to other weights.
pub async fn follow_parameters(
    channel: Peer,
    subscriber: String,
    slot: Arc<ParameterSlot>,
    mut stop: tokio::sync::watch::Receiver<bool>,
) {
    let mut backoff = Backoff::default();
    while !*stop.borrow() {
        let mut c = learner_client(&channel);
        let req = pb::ParametersRequest { subscriber: subscriber.clone(), min_version: 0 };
        match c.parameters(req).await {
            Ok(resp) => {
                let mut s = resp.into_inner();
                let mut first = true;
                loop {
                    let msg = tokio::select! {
                        m = s.message() => m,
                        _ = stop.wait_for(|s| *s) => return,
                    };
                    match msg {
                        Ok(Some(snap)) => {
                            backoff.reset();
                            let held = slot.version();
                            let went_back = first && snap.version < held;
                            first = false;
                            if snap.version <= held && !went_back {
                                continue;
                            }
                            match PolicySet::from_bytes(&snap.weights, &device()) {
                                Ok(set) => {
                                    if went_back {
                                        tracing::info!(%subscriber, held, version = snap.version, "the learner went back to an earlier version (resumed from a checkpoint); following it");
                                    }
                                    slot.publish(set)
                                }
                                Err(e) => tracing::error!(%subscriber, error = %e, "unreadable parameter snapshot"),
                            }
                        }
                        Ok(None) => break,
                        Err(e) => {
                            tracing::warn!(%subscriber, error = %e.message(), "parameter stream lost; driving on with version {}", slot.version());
                            break;
                        }
                    }
                }
            }
            Err(e) if refused(&e) => {
                tracing::error!(%subscriber, error = %e.message(), "the learner refused the credentials")
            }
            Err(e) => tracing::debug!(%subscriber, error = %e.message(), "learner unreachable"),
        }
        let wait = backoff.next_wait();
        tokio::select! {
            _ = tokio::time::sleep(wait) => {}
            _ = stop.wait_for(|s| *s) => return,
        }
    }
}

/// A role's hold on the learner's parameters: the newest set in `slot`, kept current by a follower
/// task until [`Subscription::stop`].
#[derive(Debug)]
pub struct Subscription {
    /// The newest set received.
    pub slot: Arc<ParameterSlot>,
    /// Turns true at [`Subscription::stop`]: the role's other tasks watch it too.
    pub stop: watch::Receiver<bool>,
    stop_tx: watch::Sender<bool>,
    follower: tokio::task::JoinHandle<()>,
}

impl Subscription {
    /// Tells every task watching [`Subscription::stop`] (the follower among them) to stop.
    pub fn stop(&self) {
        let _ = self.stop_tx.send(true);
    }

    /// Ends the follower at once.
    pub fn abort(&self) {
        self.follower.abort();
    }
}

/// Waits for the first parameters as `subscriber` ([`first_parameters`]), then follows the stream
/// ([`follow_parameters`]): the first set and the subscription; `None` if `shutdown` comes first.
pub async fn subscribe(
    learner: &Peer,
    subscriber: &str,
    shutdown: Pin<&mut impl Future<Output = ()>>,
) -> Result<Option<(PolicySet, Subscription)>> {
    let (stop_tx, mut stop) = watch::channel(false);
    let first = tokio::select! {
        r = first_parameters(learner.clone(), subscriber, &mut stop) => r?,
        _ = shutdown => None,
    };
    let Some(first) = first else { return Ok(None) };
    let slot = Arc::new(ParameterSlot::new(first.clone()));
    let follower = tokio::spawn(follow_parameters(learner.clone(), subscriber.to_owned(), slot.clone(), stop.clone()));
    Ok(Some((first, Subscription { slot, stop, stop_tx, follower })))
}
