//! The onboard half of a restart: the control query to the vehicle and the reading of its
//! answer.

use super::ApiError;
use airdata::keys;
use airdata::protocol::{
    self, ControlError, ControlErrorReply, RestartReply, RestartRequest, PROTOCOL_VERSION,
};
use axum::http::StatusCode;
use std::collections::BTreeMap;
use std::time::Duration;
use tokio::time::Instant;

/// Pause before asking again when a query found no one to ask.
const RETRY_PAUSE: Duration = Duration::from_millis(100);

/// Longest wait of one asking (a reply and the query's end both lost would otherwise
/// hold it to the whole timeout).
const ATTEMPT_TIMEOUT: Duration = Duration::from_secs(1);

/// What one asking came to.
enum Asked {
    /// The vehicle's answer, read.
    Answered(Result<BTreeMap<String, u32>, ApiError>),
    /// No answer (the query ended without one, or timed out): ask again.
    Nothing,
}

/// Asks vehicle `id` to restart `name` (or `all`) and returns its new epochs.
///
/// A query can end early with no reply: zenoh ends it at once when the key has no route
/// yet (a vehicle just listed, its queryable not yet routed through the router: zenoh
/// issue 2767), and it can lose a reply that comes after the query's end (issue 1734; seen
/// here while another client joined the router). Such a query, or one with no answer
/// within a second, is asked again, 100 ms later, until `timeout` has passed, with the
/// same [`RestartRequest::request_id`]: a vehicle that has done it answers again without
/// restarting twice (it answers its control queries one at a time, so a second asking
/// waits for the first's restart).
pub(super) async fn restart_onboard(
    session: &zenoh::Session,
    id: &str,
    name: &str,
    timeout: Duration,
) -> Result<BTreeMap<String, u32>, ApiError> {
    let deadline = Instant::now() + timeout;
    let request = protocol::encode(&RestartRequest {
        v: PROTOCOL_VERSION,
        request_id: rand::random(),
    });
    loop {
        let left = deadline.saturating_duration_since(Instant::now());
        match ask(session, id, name, &request, left.min(ATTEMPT_TIMEOUT)).await? {
            Asked::Answered(epochs) => return epochs,
            Asked::Nothing if Instant::now() + RETRY_PAUSE >= deadline => {
                return Err(ApiError::new(
                    StatusCode::GATEWAY_TIMEOUT,
                    format!(
                        "vehicle '{id}' did not answer within {:.1} s",
                        timeout.as_secs_f64()
                    ),
                ));
            }
            Asked::Nothing => {
                tracing::debug!(vehicle = %id, estimator = %name, "restart not answered: asked again");
                tokio::time::sleep(RETRY_PAUSE).await;
            }
        }
    }
}

/// One asking of the restart, waiting at most `wait`.
async fn ask(
    session: &zenoh::Session,
    id: &str,
    name: &str,
    request: &[u8],
    wait: Duration,
) -> Result<Asked, ApiError> {
    let replies = session
        .get(keys::control_restart(id, name))
        .payload(request.to_vec())
        .priority(crate::station::CONTROL_PRIORITY)
        .timeout(wait)
        .await
        .map_err(|e| ApiError::new(StatusCode::GATEWAY_TIMEOUT, format!("query failed: {e}")))?;
    let Ok(reply) = replies.recv_async().await else {
        return Ok(Asked::Nothing);
    };
    match reply.result() {
        Err(e) if crate::station::is_zenoh_timeout(e) => Ok(Asked::Nothing),
        r => Ok(Asked::Answered(read_reply(id, r))),
    }
}

/// The epochs of a restart reply, or the error it carries.
fn read_reply(
    id: &str,
    reply: Result<&zenoh::sample::Sample, &zenoh::query::ReplyError>,
) -> Result<BTreeMap<String, u32>, ApiError> {
    match reply {
        Ok(sample) => protocol::decode::<RestartReply>(&sample.payload().to_bytes())
            .map(|r| r.epochs)
            .map_err(|e| ApiError::new(StatusCode::BAD_GATEWAY, e.to_string())),
        Err(e) => {
            let (status, msg) = match protocol::decode::<ControlErrorReply>(&e.payload().to_bytes())
            {
                Ok(r) => match r.error {
                    ControlError::UnknownEstimator { .. } => {
                        (StatusCode::NOT_FOUND, r.error.to_string())
                    }
                    ControlError::PipelineStopped => {
                        (StatusCode::GATEWAY_TIMEOUT, r.error.to_string())
                    }
                    // the vehicle could not read what the station sent
                    other => (StatusCode::BAD_GATEWAY, other.to_string()),
                },
                Err(e) => (
                    StatusCode::BAD_GATEWAY,
                    format!("unreadable error reply: {e}"),
                ),
            };
            Err(ApiError::new(status, format!("vehicle '{id}': {msg}")))
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;
    use crate::test_support::lone_session;

    /// Answers restarts of uav-1 with epoch 7 from `after` on; the queries it answered.
    async fn vehicle_after(s: &zenoh::Session, after: Duration) -> tokio::task::JoinHandle<u32> {
        let s = s.clone();
        tokio::spawn(async move {
            tokio::time::sleep(after).await;
            let q = s.declare_queryable(keys::control("uav-1")).await.unwrap();
            let mut n = 0;
            while let Ok(Ok(query)) =
                tokio::time::timeout(Duration::from_secs(2), q.recv_async()).await
            {
                n += 1;
                let epochs = BTreeMap::from([("wenz2016".to_string(), 7)]);
                let reply = protocol::encode(&RestartReply {
                    v: PROTOCOL_VERSION,
                    epochs,
                });
                query.reply(query.key_expr().clone(), reply).await.unwrap();
            }
            n
        })
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_vehicle_whose_queryable_comes_late_is_asked_again_once_it_is_there() {
        let s = lone_session().await;
        let vehicle = vehicle_after(&s, Duration::from_millis(400)).await;
        let t0 = Instant::now();
        let epochs = restart_onboard(&s, "uav-1", "wenz2016", Duration::from_secs(3))
            .await
            .unwrap();
        assert_eq!(epochs["wenz2016"], 7);
        assert!(t0.elapsed() >= Duration::from_millis(400));
        // asked once it was there, not again after its answer
        assert_eq!(vehicle.await.unwrap(), 1);
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn no_vehicle_is_a_504_after_the_timeout_not_before() {
        let s = lone_session().await;
        let t0 = Instant::now();
        let e = restart_onboard(&s, "uav-1", "all", Duration::from_millis(600))
            .await
            .unwrap_err();
        assert_eq!(e.status, StatusCode::GATEWAY_TIMEOUT);
        assert!(e.message.contains("did not answer"), "{}", e.message);
        let took = t0.elapsed();
        assert!(took >= Duration::from_millis(450), "{took:?}");
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn a_vehicle_that_does_not_answer_is_asked_again_with_the_same_id() {
        let s = lone_session().await;
        let q = s.declare_queryable(keys::control("uav-1")).await.unwrap();
        // takes the query and never answers it
        let held = tokio::spawn(async move {
            let mut kept = Vec::new();
            while let Ok(Ok(query)) =
                tokio::time::timeout(Duration::from_secs(2), q.recv_async()).await
            {
                // (kept unanswered: dropped, a query ends at once)
                let payload = query.payload().unwrap().to_bytes().into_owned();
                kept.push((payload, query));
            }
            kept.into_iter().map(|(p, _)| p).collect::<Vec<_>>()
        });
        let e = restart_onboard(&s, "uav-1", "all", Duration::from_millis(2500))
            .await
            .unwrap_err();
        assert_eq!(e.status, StatusCode::GATEWAY_TIMEOUT);
        assert!(e.message.contains("within 2.5 s"), "{}", e.message);
        // asked after each second without an answer, always as the same request
        let asked = held.await.unwrap();
        assert!((2..=3).contains(&asked.len()), "{}", asked.len());
        let first = protocol::decode::<RestartRequest>(&asked[0]).unwrap();
        for a in &asked {
            assert_eq!(protocol::decode::<RestartRequest>(a).unwrap(), first);
        }
    }
}
