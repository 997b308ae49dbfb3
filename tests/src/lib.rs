// Test helpers: a failure to set up a test is a test failure.
#![allow(clippy::unwrap_used, clippy::expect_used)]

//! Helpers shared by the end-to-end tests.

use std::path::PathBuf;

/// Logs to stderr when `RUST_LOG` is set (e.g. `RUST_LOG=ground=debug,onboard=debug`), to
/// see why a test failed; silent otherwise. Call it first in a test; later calls do nothing.
pub fn logs_from_env() {
    if std::env::var_os("RUST_LOG").is_some() {
        let _ = tracing_subscriber::fmt()
            .with_env_filter(tracing_subscriber::EnvFilter::from_default_env())
            .with_writer(std::io::stderr)
            .try_init();
    }
}

/// A simulated flight of `scenario`, `duration_s` long, with `seed`.
pub fn sim_source(scenario: &str, duration_s: f64, seed: u64) -> onboard::node::Source {
    onboard::node::Source::open(&onboard::node::SourceSpec::Sim {
        scenario: scenario.into(),
        options: airdata::sim::SimOptions {
            duration_s: Some(duration_s),
            seed: Some(seed),
            ..Default::default()
        },
    })
    .unwrap()
}

/// The read-only reference material beside the repository (`../shared`).
pub fn reference_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../shared")
}

/// The real ArduPlane flight in the reference data.
pub fn alfa_flight() -> PathBuf {
    reference_dir().join("data/alfa_carbonz_engine_failure.csv")
}

/// The 16 JSBSim test-bed flights (`tests/testbed/flights/*.csv.gz`), sorted by name.
pub fn testbed_flights() -> Vec<PathBuf> {
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("testbed/flights");
    let mut v: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap_or_else(|e| panic!("{}: {e}", dir.display()))
        .filter_map(|e| e.ok().map(|e| e.path()))
        .filter(|p| p.to_string_lossy().ends_with(".csv.gz"))
        .collect();
    v.sort();
    assert_eq!(v.len(), 16, "test-bed flights in {}", dir.display());
    v
}

/// A minimal HTTP/1.1 client for the tests (one request per connection): returns the status
/// and the body parsed as JSON (`Null` when it is not JSON).
pub mod http {
    use std::io::{Read, Write};
    use std::net::{SocketAddr, TcpStream};
    use std::time::Duration;

    /// A response.
    #[derive(Debug, Clone)]
    pub struct Response {
        /// Status code.
        pub status: u16,
        /// Body as JSON.
        pub json: serde_json::Value,
        /// Body as text.
        pub text: String,
    }

    /// Sends `method path` with an optional bearer token (blocking; call from
    /// `spawn_blocking` in async tests).
    pub fn request(
        addr: SocketAddr,
        method: &str,
        path: &str,
        token: Option<&str>,
    ) -> std::io::Result<Response> {
        let mut s = TcpStream::connect(addr)?;
        s.set_read_timeout(Some(Duration::from_secs(10)))?;
        let auth = token
            .map(|t| format!("Authorization: Bearer {t}\r\n"))
            .unwrap_or_default();
        write!(
            s,
            "{method} {path} HTTP/1.1\r\nHost: {addr}\r\n{auth}Content-Length: 0\r\nConnection: close\r\n\r\n"
        )?;
        let mut raw = Vec::new();
        s.read_to_end(&mut raw)?;
        let text = String::from_utf8_lossy(&raw).into_owned();
        let (head, body) = text.split_once("\r\n\r\n").unwrap_or((&text, ""));
        let status = head
            .split_whitespace()
            .nth(1)
            .and_then(|c| c.parse().ok())
            .unwrap_or(0);
        let chunked = head
            .to_ascii_lowercase()
            .contains("transfer-encoding: chunked");
        let body = if chunked {
            dechunk(body)
        } else {
            body.to_string()
        };
        Ok(Response {
            status,
            json: serde_json::from_str(&body).unwrap_or(serde_json::Value::Null),
            text: body,
        })
    }

    /// [`request`] from an async test (on the blocking pool).
    pub async fn call(addr: SocketAddr, method: &str, path: &str, token: Option<&str>) -> Response {
        let (m, p, t) = (
            method.to_string(),
            path.to_string(),
            token.map(str::to_string),
        );
        tokio::task::spawn_blocking(move || request(addr, &m, &p, t.as_deref()).unwrap())
            .await
            .unwrap()
    }

    fn dechunk(mut s: &str) -> String {
        let mut out = String::new();
        while let Some((len, rest)) = s.split_once("\r\n") {
            let n = usize::from_str_radix(len.trim(), 16).unwrap_or(0);
            if n == 0 || rest.len() < n {
                break;
            }
            out.push_str(&rest[..n]);
            s = rest[n..].trim_start_matches("\r\n");
        }
        out
    }
}

/// Zenoh sessions for tests on loopback: multicast scouting off, TCP on 127.0.0.1.
pub mod loopback {
    use onboard::node::zenoh_config;
    use std::time::Duration;

    /// A session listening on a free port of 127.0.0.1, and its endpoint.
    pub async fn hub() -> (zenoh::Session, String) {
        let s = zenoh::open(zenoh_config(None, &[], &["tcp/127.0.0.1:0".into()], false).unwrap())
            .await
            .unwrap();
        let ep = s
            .info()
            .locators()
            .await
            .iter()
            .find(|l| l.protocol().as_str() == "tcp")
            .unwrap()
            .to_string();
        (s, ep)
    }

    /// A session connected to `ep`, once it sees its peer (or after 1 s).
    pub async fn peer(ep: &str) -> zenoh::Session {
        let s = zenoh::open(zenoh_config(None, &[ep.to_string()], &[], false).unwrap())
            .await
            .unwrap();
        for _ in 0..50 {
            if s.info().peers_zid().await.next().is_some() {
                break;
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        s
    }
}
