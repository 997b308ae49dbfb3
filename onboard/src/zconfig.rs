//! The Zenoh configuration of both binaries: a JSON5 file (TLS, authentication, access
//! control) used as is, command-line endpoints over it, and safe defaults for what neither
//! sets: multicast scouting off, listening on the loopback interface only.
//!
//! [`authentication`] says whether a configuration authenticates its peers, so that a node
//! running open warns about it.

use crate::node::NodeError;
use std::path::Path;

/// Where a peer listens when neither the file nor `--listen` says: the loopback interface
/// on a free port (another machine reaches it only when told to, with `--listen`).
pub const DEFAULT_LISTEN: &str = "tcp/127.0.0.1:0";

/// Zenoh configuration from a file and/or endpoints. Peer mode unless `client` is set or
/// the file says otherwise; multicast scouting off unless the file turns it on; a peer
/// listens on [`DEFAULT_LISTEN`] unless the file or `listen` names endpoints.
pub fn zenoh_config(
    file: Option<&Path>,
    connect: &[String],
    listen: &[String],
    client: bool,
) -> Result<zenoh::Config, NodeError> {
    let (mut c, set) = match file {
        Some(p) => load(p)?,
        None => {
            let mut c = zenoh::Config::default();
            // 16 batches (Zenoh's maximum, about 1 MB) instead of 2 in the data queue: a link
            // or a peer that stalls for a moment fills the queue instead of dropping samples
            // (what is dropped is recovered from the publisher's cache, but each loss is a
            // chance to lose a sample for good when a second one comes during its recovery)
            insert(&mut c, "transport/link/tx/queue/size/data", "16")?;
            (c, serde_json::Value::Null)
        }
    };
    let has = |path: &[&str]| {
        path.iter()
            .try_fold(&set, |v, k| v.get(k))
            .is_some_and(|v| !v.is_null())
    };
    if !has(&["scouting", "multicast", "enabled"]) {
        insert(&mut c, "scouting/multicast/enabled", "false")?;
    }
    let list = |v: &[String]| serde_json::to_string(v).unwrap_or_else(|_| "[]".into());
    let mode = match set.get("mode").and_then(|m| m.as_str()) {
        _ if client => "client",
        Some(m) => m,
        None => "peer",
    };
    insert(&mut c, "mode", &format!("\"{mode}\""))?;
    let client = mode == "client";
    if !connect.is_empty() {
        insert(&mut c, "connect/endpoints", &list(connect))?;
    }
    if !listen.is_empty() {
        insert(&mut c, "listen/endpoints", &list(listen))?;
    } else if !client && !has(&["listen", "endpoints"]) {
        insert(&mut c, "listen/endpoints", &list(&[DEFAULT_LISTEN.into()]))?;
    }
    Ok(c)
}

fn insert(c: &mut zenoh::Config, key: &str, json5: &str) -> Result<(), NodeError> {
    c.insert_json5(key, json5)
        .map_err(|e| NodeError::Config(format!("{key} = {json5}: {e}")))
}

/// Reads a JSON5 configuration file: Zenoh's configuration and the keys the file sets.
fn load(p: &Path) -> Result<(zenoh::Config, serde_json::Value), NodeError> {
    let bad = |e: &dyn std::fmt::Display| NodeError::Config(format!("{}: {e}", p.display()));
    let ext = p.extension().and_then(|e| e.to_str()).unwrap_or_default();
    if !matches!(ext, "json5" | "json") {
        return Err(bad(&"a Zenoh configuration must be a .json5 or .json file"));
    }
    let meta = std::fs::metadata(p).map_err(|e| bad(&e))?;
    if meta.len() > 1 << 20 {
        return Err(bad(&format!(
            "{} bytes: too large (at most 1 MiB)",
            meta.len()
        )));
    }
    let text = std::fs::read_to_string(p).map_err(|e| bad(&e))?;
    let set: serde_json::Value = json5::from_str(&text).map_err(|e| bad(&e))?;
    if !set.is_object() {
        return Err(bad(&"not a JSON5 object"));
    }
    let c = zenoh::Config::from_json5(&text).map_err(|e| bad(&e))?;
    Ok((c, set))
}

/// How a configuration authenticates the peers it talks to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Authentication {
    /// Nothing: any peer that reaches an endpoint is accepted.
    None,
    /// User and password (Zenoh's `usrpwd`).
    UserPassword,
    /// Mutual TLS on every endpoint.
    MutualTls,
}

/// What `c` does to authenticate its peers.
pub fn authentication(c: &zenoh::Config) -> Authentication {
    use serde_json::Value::Null;
    let json = |key: &str| {
        c.get_json(key)
            .ok()
            .and_then(|s| serde_json::from_str::<serde_json::Value>(&s).ok())
            .unwrap_or(Null)
    };
    let mode = json("mode");
    let mode = mode.as_str().unwrap_or("peer");
    let mut endpoints = Vec::new();
    for key in ["connect/endpoints", "listen/endpoints"] {
        match json(key) {
            // per-mode values: this mode's
            serde_json::Value::Object(o) => strings(o.get(mode).unwrap_or(&Null), &mut endpoints),
            v => strings(&v, &mut endpoints),
        }
    }
    let secure_link = |e: &String| e.starts_with("tls/") || e.starts_with("quic/");
    let mtls = json("transport/link/tls/enable_mtls") == serde_json::Value::Bool(true);
    if mtls && !endpoints.is_empty() && endpoints.iter().all(secure_link) {
        Authentication::MutualTls
    } else if json("transport/auth/usrpwd/user").is_string() {
        Authentication::UserPassword
    } else {
        Authentication::None
    }
}

/// Every string in a list of endpoints.
fn strings(v: &serde_json::Value, out: &mut Vec<String>) {
    match v {
        serde_json::Value::String(s) => out.push(s.clone()),
        serde_json::Value::Array(a) => a.iter().for_each(|x| strings(x, out)),
        _ => {}
    }
}

/// Logs a warning when `c` authenticates nobody; `role` names the node ("vehicle uav-1").
pub fn warn_if_open(c: &zenoh::Config, role: &str) {
    if authentication(c) == Authentication::None {
        tracing::warn!(
            "{role}: Zenoh runs without authentication: any peer that reaches it can read \
             its data, publish under any vehicle id and query its control keys (README, \
             Security: `ground secure-setup` makes a mutual-TLS configuration)"
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn get(c: &zenoh::Config, key: &str) -> String {
        c.get_json(key).unwrap()
    }

    #[test]
    fn defaults_listen_on_loopback_without_multicast() {
        let c = zenoh_config(None, &[], &[], false).unwrap();
        assert_eq!(get(&c, "scouting/multicast/enabled"), "false");
        assert!(get(&c, "listen/endpoints").contains(DEFAULT_LISTEN));
        assert_eq!(get(&c, "mode"), "\"peer\"");
        assert_eq!(authentication(&c), Authentication::None);
        let c = zenoh_config(None, &["tcp/127.0.0.1:7447".into()], &[], true).unwrap();
        assert_eq!(get(&c, "mode"), "\"client\"");
        assert!(!get(&c, "listen/endpoints").contains(DEFAULT_LISTEN));
    }

    #[test]
    fn a_file_silent_on_scouting_and_listening_gets_the_safe_defaults() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("z.json5");
        std::fs::write(
            &p,
            "{ // a comment\n transport: { link: { tx: { lease: 5000 } } } }",
        )
        .unwrap();
        let c = zenoh_config(Some(&p), &[], &[], false).unwrap();
        assert_eq!(get(&c, "scouting/multicast/enabled"), "false");
        assert!(get(&c, "listen/endpoints").contains(DEFAULT_LISTEN));
        // what the file sets stands
        std::fs::write(
            &p,
            "{ mode: 'router', scouting: { multicast: { enabled: true } }, \
             listen: { endpoints: ['tcp/127.0.0.1:7999'] } }",
        )
        .unwrap();
        let c = zenoh_config(Some(&p), &[], &[], false).unwrap();
        assert_eq!(get(&c, "scouting/multicast/enabled"), "true");
        assert_eq!(get(&c, "mode"), "\"router\"");
        assert!(get(&c, "listen/endpoints").contains("7999"));
        assert!(!get(&c, "listen/endpoints").contains(DEFAULT_LISTEN));
    }

    #[test]
    fn bad_files_are_refused_by_name() {
        let dir = tempfile::tempdir().unwrap();
        for (name, text, what) in [
            ("z.yaml", "mode: peer", ".json5"),
            ("z.json5", "{ mode: ", "z.json5"),
            ("z.json5", "[1, 2]", "not a JSON5 object"),
            ("z.json5", "{ mode: 'emperor' }", "z.json5"),
        ] {
            let p = dir.path().join(name);
            std::fs::write(&p, text).unwrap();
            let e = zenoh_config(Some(&p), &[], &[], false)
                .unwrap_err()
                .to_string();
            assert!(e.contains(what), "{name} {text}: {e}");
        }
    }

    #[test]
    fn mutual_tls_on_every_endpoint_counts_as_authenticated() {
        let mut c = zenoh_config(None, &["tls/127.0.0.1:7447".into()], &[], true).unwrap();
        assert_eq!(authentication(&c), Authentication::None);
        c.insert_json5("transport/link/tls/enable_mtls", "true")
            .unwrap();
        assert_eq!(authentication(&c), Authentication::MutualTls);
        let c2 = zenoh_config(None, &["tcp/127.0.0.1:7447".into()], &[], true).unwrap();
        let mut c2 = c2;
        c2.insert_json5("transport/link/tls/enable_mtls", "true")
            .unwrap();
        assert_eq!(
            authentication(&c2),
            Authentication::None,
            "a plain tcp endpoint"
        );
        c2.insert_json5("transport/auth/usrpwd/user", "\"uav-1\"")
            .unwrap();
        assert_eq!(authentication(&c2), Authentication::UserPassword);
    }
}
