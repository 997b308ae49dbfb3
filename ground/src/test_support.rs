//! Helpers of the crate's unit tests.
#![allow(clippy::unwrap_used, clippy::expect_used)]

/// A Zenoh session alone (peer, no multicast scouting, no listener): its queries reach its
/// own queryables and its publishers' caches, and nothing leaves the process.
pub(crate) async fn lone_session() -> zenoh::Session {
    let mut c = zenoh::Config::default();
    c.insert_json5("scouting/multicast/enabled", "false")
        .unwrap();
    c.insert_json5("listen/endpoints", "[]").unwrap();
    zenoh::open(c).await.unwrap()
}
