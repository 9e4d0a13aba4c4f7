//! The Zenoh side of scale-out: several `pursuit serve` instances on one prefix `P`
//! (`api/zenoh.md`, "Scale-out"). Started by the Zenoh transport ([`super::zenoh`])
//! when scale-out is on; drives [`super::ownership`] and [`super::replica`] through
//! the [`Service`]:
//!
//! - declares this instance's liveliness token `P/services/{instance}` and watches
//!   `P/services/*` (subscriber with history, and a liveliness query at start) → the
//!   live instances of [`Ownership`](super::ownership::Ownership);
//! - puts every local registration and mission change on
//!   `P/fleet/vehicles/{id}/config` / `…/mission` ([`ConfigRecord`] /
//!   [`MissionRecord`] JSON, congestion `Block`), applies the other instances' puts
//!   ([`Service::apply_change`], last writer wins, persisted);
//! - answers the queryable `P/fleet/vehicles/**` with every record it holds, and
//!   catches up at start by querying it (every instance's records, configurations
//!   first) before it claims any vehicle; it also puts its id on `P/fleet/sync`, on
//!   which every other instance puts all its records again (the query alone did not
//!   always reach the others through a router in the tests);
//! - follows the plans other instances publish on `P/vehicles/*/plan` (their seal
//!   checked under the master key when plans are signed): their epoch and `seq` for the
//!   take-over, the plan itself as the vehicle's current plan on this instance.

use super::handler::Service;
use super::replica::{Change, ConfigRecord, Field, MissionRecord};
use super::zenoh::{json_encoding, Keys, PlanSigner};
use crate::wire::signing;
use crate::wire::Plan;
use ::zenoh::qos::CongestionControl;
use ::zenoh::query::{ConsolidationMode, QueryTarget};
use ::zenoh::sample::{Sample, SampleKind};
use ::zenoh::Session;
use serde::Deserialize;
use std::time::Duration;
use tokio::sync::broadcast::error::RecvError;

/// How long a starting instance waits for the other instances' records and tokens.
pub const CATCH_UP_TIMEOUT: Duration = Duration::from_secs(3);

/// The running scale-out side of one transport.
pub struct Cluster {
    stop: tokio::sync::watch::Sender<bool>,
    task: tokio::task::JoinHandle<()>,
}

/// What a follower reads first of a published plan: who published it.
#[derive(Deserialize)]
struct Publisher {
    #[serde(default)]
    instance: Option<String>,
}

impl Cluster {
    /// Turns scale-out on for `service` as `instance` on `session`, catches up with the
    /// other instances (records, then live tokens), declares ownership ready and keeps
    /// serving until [`Self::stop`].
    ///
    /// # Errors
    /// When scale-out is already on or a declaration fails.
    pub async fn start(
        session: &Session,
        keys: &Keys,
        service: &Service,
        instance: &str,
        signer: &PlanSigner,
    ) -> anyhow::Result<Self> {
        let zerr = |what: &str, e: ::zenoh::Error| anyhow::anyhow!("declaring {what}: {e}");
        let changes = service.enable_scale_out(instance)?;
        let services = session
            .liveliness()
            .declare_subscriber(keys.all_services())
            .history(true)
            .await
            .map_err(|e| zerr("the instance liveliness subscriber", e))?;
        let records = session
            .declare_subscriber(keys.fleet_all())
            .await
            .map_err(|e| zerr("the fleet record subscriber", e))?;
        let plans = session
            .declare_subscriber(keys.all_vehicles("plan"))
            .await
            .map_err(|e| zerr("the plan follower", e))?;
        let queryable = session
            .declare_queryable(keys.fleet_all())
            .await
            .map_err(|e| zerr("the fleet record queryable", e))?;
        let syncs = session
            .declare_subscriber(keys.fleet_sync())
            .await
            .map_err(|e| zerr("the fleet sync subscriber", e))?;
        catch_up(session, keys, service, instance).await;
        // And ask every instance to put its records again (they arrive on `records`).
        if let Err(e) = session.put(keys.fleet_sync(), instance.to_string()).await {
            tracing::warn!("scale-out: asking for the fleet records: {e}");
        }
        let token = session
            .liveliness()
            .declare_token(keys.service(instance))
            .await
            .map_err(|e| zerr("the instance liveliness token", e))?;
        // The tokens that existed before this instance started.
        match session
            .liveliness()
            .get(keys.all_services())
            .timeout(CATCH_UP_TIMEOUT)
            .await
        {
            Ok(replies) => {
                while let Ok(reply) = replies.recv_async().await {
                    if let Ok(s) = reply.result() {
                        if let Some(id) = keys.service_id(s.key_expr().as_str()) {
                            service.ownership().join(id);
                        }
                    }
                }
            }
            Err(e) => tracing::warn!("querying the live instances: {e}"),
        }
        service.ownership().set_ready();
        tracing::info!(instance, live = ?service.ownership().live(), "scale-out: ownership ready");

        let (stop, mut stop_rx) = tokio::sync::watch::channel(false);
        let (session, keys, service, me) = (
            session.clone(),
            keys.clone(),
            service.clone(),
            instance.to_string(),
        );
        let signer = signer.clone();
        let max_payload = service.config().limits.max_body_bytes;
        let task = tokio::spawn(async move {
            let mut changes = changes;
            loop {
                tokio::select! {
                    _ = stop_rx.changed() => break,
                    s = services.recv_async() => {
                        let Ok(s) = s else { break };
                        let Some(id) = keys.service_id(s.key_expr().as_str()) else { continue };
                        if id == me {
                            continue;
                        }
                        match s.kind() {
                            SampleKind::Put => {
                                tracing::info!(instance = id, "scale-out: instance joined");
                                service.ownership().join(id);
                            }
                            SampleKind::Delete => {
                                tracing::warn!(instance = id, "scale-out: instance left, taking over its vehicles");
                                service.ownership().leave(id);
                            }
                        }
                    }
                    s = records.recv_async() => {
                        let Ok(s) = s else { break };
                        if s.payload().len() > max_payload {
                            tracing::warn!(key = %s.key_expr(), "fleet record over --max-body-bytes ignored");
                            continue;
                        }
                        if let Some(change) = decode_record(&keys, &s) {
                            if change.version().instance.as_str() != me {
                                apply(&service, change).await;
                            }
                        }
                    }
                    s = plans.recv_async() => {
                        let Ok(s) = s else { break };
                        follow(&keys, &service, &signer, &me, &s);
                    }
                    s = syncs.recv_async() => {
                        let Ok(s) = s else { break };
                        let from = s.payload().try_to_string().map(|c| c.into_owned()).unwrap_or_default();
                        if from != me {
                            for c in service.replica_snapshot() {
                                put_record(&session, &keys, &c).await;
                            }
                        }
                    }
                    q = queryable.recv_async() => {
                        let Ok(q) = q else { break };
                        for c in service.replica_snapshot() {
                            let (key, body) = encode_record(&keys, &c);
                            if let Err(e) = q.reply(key, body).encoding(json_encoding()).await {
                                tracing::debug!("replying with a fleet record: {e}");
                                break;
                            }
                        }
                    }
                    c = changes.recv() => match c {
                        Ok(c) => put_record(&session, &keys, &c).await,
                        Err(RecvError::Lagged(n)) => {
                            tracing::warn!(missed = n, "scale-out: change channel lagged, republishing every record");
                            for c in service.replica_snapshot() {
                                put_record(&session, &keys, &c).await;
                            }
                        }
                        Err(RecvError::Closed) => break,
                    },
                }
            }
            // Pending local changes still go out before the token goes.
            while let Ok(c) = changes.try_recv() {
                put_record(&session, &keys, &c).await;
            }
            let _ = token.undeclare().await;
            let _ = services.undeclare().await;
            let _ = records.undeclare().await;
            let _ = plans.undeclare().await;
            let _ = queryable.undeclare().await;
            let _ = syncs.undeclare().await;
        });
        Ok(Self { stop, task })
    }

    /// Publishes the changes still pending, withdraws the instance's token (the other
    /// instances take its vehicles over) and undeclares everything.
    pub async fn stop(self) {
        let _ = self.stop.send(true);
        let _ = self.task.await;
    }
}

async fn apply(service: &Service, change: Change) {
    let vehicle = change.vehicle().to_string();
    match service.apply_change(change).await {
        Ok(true) => tracing::debug!(vehicle = %vehicle, "scale-out: replicated change applied"),
        Ok(false) => {}
        Err(p) => {
            tracing::warn!(vehicle = %vehicle, code = %p.code, "scale-out: replicated change refused: {}", p.detail);
        }
    }
}

/// Queries every instance's records and applies them, configurations first.
async fn catch_up(session: &Session, keys: &Keys, service: &Service, me: &str) {
    let replies = match session
        .get(keys.fleet_all())
        .target(QueryTarget::All)
        .consolidation(ConsolidationMode::None)
        .timeout(CATCH_UP_TIMEOUT)
        .await
    {
        Ok(r) => r,
        Err(e) => {
            tracing::warn!("scale-out: catching up: {e}");
            return;
        }
    };
    let mut got = Vec::new();
    while let Ok(reply) = replies.recv_async().await {
        if let Ok(s) = reply.result() {
            if let Some(c) = decode_record(keys, s) {
                if c.version().instance.as_str() != me {
                    got.push(c);
                }
            }
        }
    }
    got.sort_by_key(|c| matches!(c, Change::Mission(..)));
    let n = got.len();
    for c in got {
        apply(service, c).await;
    }
    tracing::info!(records = n, "scale-out: caught up");
}

fn encode_record(keys: &Keys, c: &Change) -> (String, Vec<u8>) {
    match c {
        Change::Config(id, r) => (
            keys.fleet_record(id, Field::Config),
            serde_json::to_vec(r).unwrap_or_default(),
        ),
        Change::Mission(id, r) => (
            keys.fleet_record(id, Field::Mission),
            serde_json::to_vec(r).unwrap_or_default(),
        ),
    }
}

async fn put_record(session: &Session, keys: &Keys, c: &Change) {
    let (key, body) = encode_record(keys, c);
    if let Err(e) = session
        .put(key, body)
        .encoding(json_encoding())
        .congestion_control(CongestionControl::Block)
        .await
    {
        tracing::warn!(vehicle = c.vehicle(), "scale-out: publishing a record: {e}");
    }
}

/// A record put or reply on `P/fleet/vehicles/{id}/{config|mission}`; `None` (logged)
/// for another key or a payload that is not a record.
fn decode_record(keys: &Keys, s: &Sample) -> Option<Change> {
    let (id, field) = keys.fleet_key(s.key_expr().as_str())?;
    let bytes = s.payload().to_bytes();
    let change = match field {
        Field::Config => serde_json::from_slice::<ConfigRecord>(&bytes)
            .map(|r| Change::Config(id.to_string(), r)),
        Field::Mission => serde_json::from_slice::<MissionRecord>(&bytes)
            .map(|r| Change::Mission(id.to_string(), r)),
    };
    change
        .map_err(|e| tracing::warn!(key = %s.key_expr(), "not a fleet record: {e}"))
        .ok()
}

/// Follows a plan another instance published (see the module doc).
fn follow(keys: &Keys, service: &Service, signer: &PlanSigner, me: &str, s: &Sample) {
    let Some(id) = keys.vehicle_id(s.key_expr().as_str()) else {
        return;
    };
    let bytes = s.payload().to_bytes();
    if bytes.len() > service.config().limits.max_body_bytes {
        return;
    }
    let Ok(publisher) = serde_json::from_slice::<Publisher>(&bytes) else {
        return;
    };
    if publisher.instance.as_deref() == Some(me) {
        return;
    }
    let seal = s.attachment().map(|a| a.to_bytes());
    let key = signer.vehicle_key(id);
    let epoch = match signing::check(key.as_ref(), id, &bytes, seal.as_deref()) {
        Ok(e) => e,
        Err(e) => {
            tracing::debug!(vehicle = id, "scale-out: plan not followed: {e}");
            return;
        }
    };
    let Ok(plan) = serde_json::from_slice::<Plan>(&bytes) else {
        return;
    };
    if plan.vehicle != id {
        return;
    }
    service.ownership().saw_plan(id, epoch, plan.seq);
    service.follow_plan(id, plan);
}
