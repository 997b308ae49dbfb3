//! The station's questions to a vehicle's control queryable: its configuration (asked
//! again until it comes) and the end-of-flight acknowledgement.

use super::link::Tx;
use super::Event;
use airdata::estimators::AircraftInfo;
use airdata::keys;
use airdata::protocol::{self, EndAck, FlightId, NodeDescription};
use std::time::Duration;

/// Whether an error reply is Zenoh's own answer to a query that timed out (from the
/// session or a router), not the vehicle's.
pub(crate) fn is_zenoh_timeout(e: &zenoh::query::ReplyError) -> bool {
    *e.payload().to_bytes() == *b"Timeout"
}

/// An error reply's text, at most 200 characters (for a log line or an error message).
fn error_text(e: &zenoh::query::ReplyError) -> String {
    let text = e.payload().try_to_string().unwrap_or_default().into_owned();
    text.chars().take(200).collect()
}

/// Times the end-of-flight acknowledgement is sent when no answer comes (with the same
/// [`EndAck::ack_id`]: a node that got it already does not count it twice).
const ACK_ATTEMPTS: u32 = 3;

/// Pause between two acknowledgements.
const ACK_RETRY_PAUSE: Duration = Duration::from_millis(200);

/// Tells a vehicle that the station holds its whole flight.
pub(super) fn spawn_end_ack(session: &zenoh::Session, vehicle: &str, mut ack: EndAck) {
    ack.ack_id.get_or_insert_with(rand::random);
    let (sc, v) = (session.clone(), vehicle.to_string());
    tokio::spawn(async move {
        if let Err(why) = send_end_ack(&sc, &v, &ack, CONFIG_TIMEOUT).await {
            tracing::warn!(vehicle = %v, "end of flight acknowledgement: {why}");
        }
    });
}

/// Sends the acknowledgement until the node answers it, at most [`ACK_ATTEMPTS`] times,
/// each waiting `timeout`: a query can end without an answer when the node's queryable
/// is not routed yet or its reply is lost (see `api::control`). The node's refusal is
/// final.
async fn send_end_ack(
    session: &zenoh::Session,
    vehicle: &str,
    ack: &EndAck,
    timeout: Duration,
) -> Result<(), String> {
    let payload = protocol::encode(ack);
    let mut why = String::new();
    for attempt in 1..=ACK_ATTEMPTS {
        if attempt > 1 {
            tokio::time::sleep(ACK_RETRY_PAUSE).await;
        }
        let replies = session
            .get(keys::control_ack(vehicle))
            .payload(payload.clone())
            .priority(CONTROL_PRIORITY)
            .timeout(timeout)
            .await
            .map_err(|e| format!("not sent: {e}"))?;
        match replies.recv_async().await {
            Ok(r) => match r.result() {
                Ok(_) => return Ok(()),
                Err(e) if is_zenoh_timeout(e) => why = "no answer in time".into(),
                Err(e) => return Err(format!("refused: {}", error_text(e))),
            },
            Err(_) => why = "the query ended without an answer".into(),
        }
        tracing::debug!(
            vehicle,
            attempt,
            "end of flight acknowledgement not answered: {why}"
        );
    }
    Err(format!(
        "not answered after {ACK_ATTEMPTS} attempts ({why}; the node may have it and gone)"
    ))
}

/// Asks a vehicle for its configuration; the answer (or its absence after 3 s) comes back
/// as an [`Event::Config`].
pub(super) fn spawn_config_query(session: &zenoh::Session, vehicle: &str, tx: &Tx) {
    let (tc, vc, sc) = (tx.clone(), vehicle.to_string(), session.clone());
    tokio::spawn(async move {
        let mut pause = CONFIG_RETRY_PAUSE;
        let mut attempt = 1;
        let cfg = loop {
            match ask_config(&sc, &vc).await {
                Ok(cfg) => break Some(cfg),
                Err(Asked::Refused(why)) => {
                    tracing::warn!(vehicle = %vc, "configuration refused: {why}");
                    break None;
                }
                Err(Asked::NoAnswer(why)) if attempt >= CONFIG_ATTEMPTS => {
                    tracing::warn!(
                        vehicle = %vc,
                        "no configuration after {attempt} attempts ({why}): no ground copy"
                    );
                    break None;
                }
                Err(Asked::NoAnswer(why)) => {
                    tracing::debug!(vehicle = %vc, attempt, "configuration not answered: {why}");
                    tokio::time::sleep(pause).await;
                    pause *= 2;
                    attempt += 1;
                }
            }
        };
        tc.send_waiting(Event::Config(vc, Box::new(cfg))).await;
    });
}

/// Times a vehicle's configuration is asked for before its flight goes without a ground
/// copy; between them a pause from [`CONFIG_RETRY_PAUSE`], doubling (in all, with the
/// [`CONFIG_TIMEOUT`]s, about 23 s; its frames are held meanwhile). Asked once, a fleet of
/// 400 starting at once behind a router left 303 vehicles without a ground copy (session 23).
const CONFIG_ATTEMPTS: u32 = 5;

/// The priority of the station's questions to a vehicle (its configuration, the end's
/// acknowledgement), and so of their answers: above the raw frames and estimates (Zenoh's
/// default, `Data`), so that they do not wait behind them in a loaded queue. (Behind a
/// router, asked at `Data`, 200 of 300 and 303 of 400 vehicles had no answer within 3 s,
/// five times in a row; at this priority 300 of 300 were answered in one run, but 37 of
/// 400 in another: not the whole cause, session 23.)
pub(crate) const CONTROL_PRIORITY: zenoh::qos::Priority = zenoh::qos::Priority::InteractiveHigh;

/// How long one question waits for its answer.
const CONFIG_TIMEOUT: Duration = Duration::from_secs(3);

/// The first pause between two questions.
const CONFIG_RETRY_PAUSE: Duration = Duration::from_millis(500);

/// Why a vehicle's configuration did not come.
#[derive(Debug)]
enum Asked {
    /// No answer, or an error answer: worth asking again.
    NoAnswer(String),
    /// An answer that is not a configuration: the vehicle's, final.
    Refused(String),
}

/// Asks a vehicle for its configuration once: its flight, its model, whether it has
/// control surfaces.
async fn ask_config(
    session: &zenoh::Session,
    vehicle: &str,
) -> Result<(FlightId, AircraftInfo, bool), Asked> {
    let replies = session
        .get(keys::control_config(vehicle))
        .priority(CONTROL_PRIORITY)
        .timeout(CONFIG_TIMEOUT)
        .await
        .map_err(|e| Asked::NoAnswer(format!("the query failed: {e}")))?;
    let reply = replies
        .recv_async()
        .await
        .map_err(|_| Asked::NoAnswer("the query ended without a reply".into()))?;
    // (Zenoh answers a query that timed out with the error "Timeout")
    let sample = reply
        .result()
        .map_err(|e| Asked::NoAnswer(format!("an error reply: '{}'", error_text(e))))?;
    let d = protocol::decode::<NodeDescription>(&sample.payload().to_bytes())
        .map_err(|e| Asked::Refused(e.to_string()))?;
    // the ground copy runs on exactly the model the vehicle flies
    Ok((d.flight, d.aircraft, d.has_controls))
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]
    use super::*;
    use crate::test_support::lone_session;

    fn ack() -> EndAck {
        EndAck {
            ack_id: Some(9),
            v: protocol::PROTOCOL_VERSION,
            flight: FlightId::new(1, 2),
            frames_received: 10,
            frames_missed: 0,
            estimates_received: 2,
            estimates_missed: 0,
        }
    }

    /// A node's control queryable from `after` on, answering acknowledgements (refusing
    /// them with `refuse`); the acknowledgements it got.
    fn node_after(
        s: &zenoh::Session,
        after: Duration,
        refuse: Option<&'static str>,
    ) -> tokio::task::JoinHandle<Vec<EndAck>> {
        let s = s.clone();
        tokio::spawn(async move {
            tokio::time::sleep(after).await;
            let q = s.declare_queryable(keys::control("uav-1")).await.unwrap();
            let mut got = Vec::new();
            while let Ok(Ok(query)) =
                tokio::time::timeout(Duration::from_millis(1500), q.recv_async()).await
            {
                let bytes = query.payload().unwrap().to_bytes().into_owned();
                got.push(protocol::decode::<EndAck>(&bytes).unwrap());
                match refuse {
                    None => {
                        query
                            .reply(query.key_expr().clone(), Vec::<u8>::new())
                            .await
                    }
                    Some(why) => query.reply_err(why).await,
                }
                .unwrap();
            }
            got
        })
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn an_acknowledgement_that_found_no_node_yet_is_sent_again() {
        let s = lone_session().await;
        // the first attempt finds no queryable; the second (after 200 ms) does
        let node = node_after(&s, Duration::from_millis(100), None);
        tokio::time::sleep(Duration::from_millis(20)).await;
        send_end_ack(&s, "uav-1", &ack(), Duration::from_secs(1))
            .await
            .unwrap();
        assert_eq!(node.await.unwrap(), vec![ack()]);
    }

    #[tokio::test(flavor = "multi_thread", worker_threads = 2)]
    async fn no_node_is_said_after_the_attempts_and_a_refusal_at_once() {
        let s = lone_session().await;
        let e = send_end_ack(&s, "uav-1", &ack(), Duration::from_millis(300))
            .await
            .unwrap_err();
        assert!(e.contains("after 3 attempts"), "{e}");
        let node = node_after(&s, Duration::ZERO, Some("bad request"));
        tokio::time::sleep(Duration::from_millis(100)).await;
        let e = send_end_ack(&s, "uav-1", &ack(), Duration::from_secs(1))
            .await
            .unwrap_err();
        assert!(e.contains("refused: bad request"), "{e}");
        assert_eq!(node.await.unwrap().len(), 1);
    }
}
