//! Zenoh security that ships: `ground secure-setup` makes a certificate authority, one
//! certificate per node and the Zenoh configurations of a router, a ground station and its
//! vehicles; `ground router` runs the router.
//!
//! Every node connects to the router over TLS and proves who it is with a certificate of
//! this authority (mutual TLS, the default: a peer without one gets no link at all) or with
//! a user name and password (`--auth usrpwd`); the router's access-control list, keyed on
//! the certificates' common names or the user names, lets
//! - the ground (common name [`GROUND_NAME`]) do anything under `airdata/**`,
//! - a vehicle publish, declare queryables and liveliness tokens, and reply, only under its
//!   own `airdata/<id>/**`, and send no query at all (so no vehicle reaches another's
//!   `control/**`),
//! - nobody else anything.
//!
//! The configurations are JSON5 files for `--zenoh-config`; they work with `zenohd` too.

use airdata::keys;
use rcgen::{
    BasicConstraints, CertificateParams, DistinguishedName, DnType, ExtendedKeyUsagePurpose, IsCa,
    Issuer, KeyPair, KeyUsagePurpose,
};
use serde_json::{json, Value};
use std::path::{Path, PathBuf};

/// The common name of the ground station's certificate (no vehicle may take it).
pub const GROUND_NAME: &str = "airdata-ground";

/// The common name of the router's certificate.
pub const ROUTER_NAME: &str = "airdata-router";

/// What went wrong making a setup.
#[derive(Debug, thiserror::Error)]
pub enum SecureError {
    /// A file could not be written.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// A certificate could not be made.
    #[error("certificate for {name}: {source}")]
    Certificate {
        /// Whose.
        name: String,
        /// Why.
        source: rcgen::Error,
    },
    /// A vehicle id that cannot be used.
    #[error("vehicle id {0:?}: {1}")]
    Vehicle(String, String),
    /// The output folder already holds a certificate authority.
    #[error("{0} exists: a setup is there already (remove it or choose another --out)")]
    Exists(PathBuf),
}

/// Arguments of `ground secure-setup`.
#[derive(Debug, Clone, clap::Args)]
pub struct SetupArgs {
    /// Folder to write the certificates, keys and configurations into (created).
    #[arg(long)]
    pub out: PathBuf,
    /// Vehicle id to make a certificate and configuration for (repeatable).
    #[arg(long = "vehicle", required = true)]
    pub vehicles: Vec<String>,
    /// Host name or IP address the vehicles and the ground reach the router at (in the
    /// router's certificate).
    #[arg(long, default_value = "127.0.0.1")]
    pub router_host: String,
    /// TLS port of the router.
    #[arg(long, default_value_t = 7447)]
    pub router_port: u16,
    /// Validity of the certificates, days.
    #[arg(long, default_value_t = 365)]
    pub days: u32,
    /// How nodes prove who they are to the router.
    #[arg(long, value_enum, default_value_t = Auth::Mtls)]
    pub auth: Auth,
}

/// How nodes authenticate to the router (the router always proves itself with its
/// certificate, and every link is TLS).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Auth {
    /// A certificate per node (mutual TLS); the access-control list knows nodes by their
    /// certificates' common names.
    Mtls,
    /// A user name and a random password per node (Zenoh's `usrpwd`), held in the node's
    /// configuration file; the access-control list knows nodes by their user names.
    Usrpwd,
}

/// The configuration files a setup wrote.
#[derive(Debug, Clone, PartialEq)]
pub struct Setup {
    /// The router's configuration.
    pub router: PathBuf,
    /// The ground station's configuration.
    pub ground: PathBuf,
    /// Each vehicle's id and configuration.
    pub vehicles: Vec<(String, PathBuf)>,
}

/// Makes the certificate authority, the certificates and the configurations in `args.out`.
pub fn setup(args: &SetupArgs) -> Result<Setup, SecureError> {
    for v in &args.vehicles {
        keys::check_vehicle(v).map_err(|e| SecureError::Vehicle(v.clone(), e.to_string()))?;
        if v == GROUND_NAME || v == ROUTER_NAME {
            return Err(SecureError::Vehicle(v.clone(), "reserved".into()));
        }
    }
    let out = &args.out;
    std::fs::create_dir_all(out).map_err(|e| io(out, e))?;
    if out.join("ca.pem").exists() {
        return Err(SecureError::Exists(out.join("ca.pem")));
    }
    let (ca_params, ca_key) = authority(args.days)?;
    write(
        &out.join("ca.pem"),
        &cert_pem("airdata CA", &ca_params, &ca_key, None)?,
        false,
    )?;
    write(&out.join("ca.key"), &ca_key.serialize_pem(), true)?;
    let issuer = Issuer::new(ca_params, ca_key);
    let mut names = vec![ROUTER_NAME.to_string(), GROUND_NAME.to_string()];
    names.extend(args.vehicles.iter().cloned());
    let mtls = args.auth == Auth::Mtls;
    for name in names.iter().filter(|n| mtls || *n == ROUTER_NAME) {
        let host = (name == ROUTER_NAME).then_some(args.router_host.as_str());
        let (params, key) = leaf(name, host, args.days)?;
        let pem = cert_pem(name, &params, &key, Some(&issuer))?;
        write(&out.join(format!("{name}.pem")), &pem, false)?;
        write(&out.join(format!("{name}.key")), &key.serialize_pem(), true)?;
    }
    // user/password: one random password per node, the router's dictionary of them all
    let passwords: std::collections::BTreeMap<&str, String> = names[1..]
        .iter()
        .map(|n| (n.as_str(), format!("{:032x}", rand::random::<u128>())))
        .collect();
    let users = (!mtls).then(|| out.join("router-users.txt"));
    if let Some(u) = &users {
        let lines: String = passwords
            .iter()
            .map(|(n, p)| format!("{n}:{p}\n"))
            .collect();
        write(u, &lines, true)?;
    }
    let endpoint = format!("tls/{}:{}", args.router_host, args.router_port);
    let router = out.join("router.json5");
    let rc = router_config(out, &endpoint, &args.vehicles, users.as_deref());
    write(&router, &pretty(&rc), false)?;
    let client = |name: &str, file: &Path| {
        let password = (!mtls).then(|| passwords[name].as_str());
        let c = client_config(out, name, &endpoint, password);
        write(file, &pretty(&c), password.is_some())
    };
    let ground = out.join("ground.json5");
    client(GROUND_NAME, &ground)?;
    let mut vehicles = Vec::new();
    for v in &args.vehicles {
        let p = out.join(format!("vehicle-{v}.json5"));
        client(v, &p)?;
        vehicles.push((v.clone(), p));
    }
    Ok(Setup {
        router,
        ground,
        vehicles,
    })
}

fn io(path: &Path, source: std::io::Error) -> SecureError {
    SecureError::Io {
        path: path.to_path_buf(),
        source,
    }
}

/// Writes a file; a private key readable by its owner only.
fn write(path: &Path, text: &str, private: bool) -> Result<(), SecureError> {
    use std::io::Write;
    let mut o = std::fs::OpenOptions::new();
    o.write(true).create_new(true);
    #[cfg(unix)]
    if private {
        use std::os::unix::fs::OpenOptionsExt;
        o.mode(0o600);
    }
    #[cfg(not(unix))]
    let _ = private;
    let mut f = o.open(path).map_err(|e| io(path, e))?;
    f.write_all(text.as_bytes()).map_err(|e| io(path, e))?;
    f.sync_all().map_err(|e| io(path, e))
}

fn cert_err(name: &str) -> impl FnOnce(rcgen::Error) -> SecureError + '_ {
    move |source| SecureError::Certificate {
        name: name.to_string(),
        source,
    }
}

fn validity(p: &mut CertificateParams, days: u32) {
    let now = time::OffsetDateTime::now_utc();
    p.not_before = now - time::Duration::hours(1);
    p.not_after = now + time::Duration::days(i64::from(days));
}

fn authority(days: u32) -> Result<(CertificateParams, KeyPair), SecureError> {
    let name = "airdata CA";
    let key = KeyPair::generate().map_err(cert_err(name))?;
    let mut p = CertificateParams::default();
    p.distinguished_name = DistinguishedName::new();
    p.distinguished_name.push(DnType::CommonName, name);
    p.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
    p.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
    validity(&mut p, days);
    Ok((p, key))
}

/// A node's certificate: its common name is what the access-control list knows it by; the
/// router's also names the host it is reached at.
fn leaf(
    name: &str,
    host: Option<&str>,
    days: u32,
) -> Result<(CertificateParams, KeyPair), SecureError> {
    let key = KeyPair::generate().map_err(cert_err(name))?;
    let mut sans = vec![name.to_string()];
    if let Some(h) = host {
        sans.extend([h.to_string(), "localhost".into()]);
    }
    let mut p = CertificateParams::new(sans).map_err(cert_err(name))?;
    p.distinguished_name = DistinguishedName::new();
    p.distinguished_name.push(DnType::CommonName, name);
    p.key_usages = vec![KeyUsagePurpose::DigitalSignature];
    p.extended_key_usages = vec![
        ExtendedKeyUsagePurpose::ServerAuth,
        ExtendedKeyUsagePurpose::ClientAuth,
    ];
    validity(&mut p, days);
    Ok((p, key))
}

fn cert_pem(
    name: &str,
    p: &CertificateParams,
    key: &KeyPair,
    issuer: Option<&Issuer<'_, KeyPair>>,
) -> Result<String, SecureError> {
    let cert = match issuer {
        Some(i) => p.signed_by(key, i),
        None => p.self_signed(key),
    }
    .map_err(cert_err(name))?;
    Ok(cert.pem())
}

fn path(dir: &Path, file: &str) -> String {
    dir.join(file).display().to_string()
}

fn pretty(v: &Value) -> String {
    let mut s = serde_json::to_string_pretty(v).unwrap_or_default();
    s.push('\n');
    s
}

/// A vehicle's or the ground's configuration: a client of the router over TLS, proving
/// itself with its certificate (mutual TLS) or, given a password, with its user name and
/// password.
pub fn client_config(dir: &Path, name: &str, endpoint: &str, password: Option<&str>) -> Value {
    let mut tls = json!({
        "root_ca_certificate": path(dir, "ca.pem"),
        "enable_mtls": password.is_none(),
        "verify_name_on_connect": true,
    });
    let mut c = json!({
        "mode": "client",
        "connect": { "endpoints": [endpoint] },
        "scouting": { "multicast": { "enabled": false }, "gossip": { "enabled": false } },
    });
    match password {
        None => {
            tls["connect_private_key"] = json!(path(dir, &format!("{name}.key")));
            tls["connect_certificate"] = json!(path(dir, &format!("{name}.pem")));
            c["transport"] = json!({ "link": { "tls": tls } });
        }
        Some(p) => {
            c["transport"] = json!({
                "link": { "tls": tls },
                "auth": { "usrpwd": { "user": name, "password": p } },
            });
        }
    }
    c
}

const ALL_MESSAGES: [&str; 9] = [
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "reply",
    "declare_queryable",
    "liveliness_token",
    "liveliness_query",
    "declare_liveliness_subscriber",
];

/// The router's configuration: TLS only, its clients authenticated by their certificates
/// (mutual TLS) or, given the dictionary file, by user name and password; and the
/// access-control list.
pub fn router_config(
    dir: &Path,
    endpoint: &str,
    vehicles: &[String],
    users: Option<&Path>,
) -> Value {
    let who = |name: &str| match users {
        None => json!({ "id": name, "cert_common_names": [name] }),
        Some(_) => json!({ "id": name, "usernames": [name] }),
    };
    let mut rules = vec![json!({
        "id": "ground", "permission": "allow", "flows": ["ingress", "egress"],
        "messages": ALL_MESSAGES, "key_exprs": [format!("{}/**", keys::ROOT)],
    })];
    let mut subjects = vec![who(GROUND_NAME)];
    let mut policies = vec![json!({ "rules": ["ground"], "subjects": [GROUND_NAME] })];
    for v in vehicles {
        // what a vehicle may send: its own keys, no queries
        let own: Vec<&str> = ALL_MESSAGES
            .iter()
            .copied()
            .filter(|m| !matches!(*m, "query" | "liveliness_query"))
            .collect();
        rules.push(json!({
            "id": format!("{v}-out"), "permission": "allow", "flows": ["ingress"],
            "messages": own, "key_exprs": [format!("{}/{v}/**", keys::ROOT)],
        }));
        // what reaches it: only what the ground may send (the ground's queries and
        // declarations carry wildcards such as `airdata/*/sensors`)
        rules.push(json!({
            "id": format!("{v}-in"), "permission": "allow", "flows": ["egress"],
            "messages": ALL_MESSAGES, "key_exprs": [format!("{}/**", keys::ROOT)],
        }));
        subjects.push(who(v));
        policies.push(json!({ "rules": [format!("{v}-out"), format!("{v}-in")], "subjects": [v] }));
    }
    let mut c = json!({
        "mode": "router",
        "listen": { "endpoints": [endpoint] },
        "connect": { "endpoints": [] },
        "scouting": { "multicast": { "enabled": false }, "gossip": { "enabled": false } },
        "transport": { "link": { "tls": {
            "root_ca_certificate": path(dir, "ca.pem"),
            "listen_private_key": path(dir, &format!("{ROUTER_NAME}.key")),
            "listen_certificate": path(dir, &format!("{ROUTER_NAME}.pem")),
            "enable_mtls": users.is_none(),
            "close_link_on_expiration": true,
        } } },
        "access_control": {
            "enabled": true,
            "default_permission": "deny",
            "rules": rules,
            "subjects": subjects,
            "policies": policies,
        },
    });
    if let Some(u) = users {
        c["transport"]["auth"] =
            json!({ "usrpwd": { "dictionary_file": u.display().to_string() } });
    }
    c
}

/// `ground router`: a Zenoh router on `config` until `shutdown`.
pub async fn router(
    mut config: zenoh::Config,
    shutdown: impl std::future::Future<Output = ()>,
) -> Result<(), zenoh::Error> {
    // a router whatever the configuration file says (without one, the default is a peer)
    config
        .insert_json5("mode", "\"router\"")
        .map_err(|e| format!("mode: {e}"))?;
    let session = zenoh::open(config).await?;
    for l in session.info().locators().await {
        tracing::info!(%l, "router listening");
    }
    shutdown.await;
    session.close().await
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Where the shipped examples (`deploy/zenoh/`) expect the certificates.
    const EXAMPLE_DIR: &str = "/etc/airdata/zenoh";

    fn args(out: &Path) -> SetupArgs {
        SetupArgs {
            out: out.to_path_buf(),
            vehicles: vec!["uav-1".into()],
            router_host: "127.0.0.1".into(),
            router_port: 7447,
            days: 1,
            auth: Auth::Mtls,
        }
    }

    #[test]
    fn the_shipped_examples_are_what_the_generator_writes() {
        let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/zenoh");
        let ex = Path::new(EXAMPLE_DIR);
        let ep = "tls/127.0.0.1:7447";
        let vehicles = ["uav-1".to_string()];
        for (file, v) in [
            ("router.json5", router_config(ex, ep, &vehicles, None)),
            ("ground.json5", client_config(ex, GROUND_NAME, ep, None)),
            ("vehicle-uav-1.json5", client_config(ex, "uav-1", ep, None)),
        ] {
            let p = dir.join(file);
            if std::env::var_os("UPDATE_EXAMPLES").is_some() {
                std::fs::create_dir_all(&dir).unwrap();
                std::fs::write(&p, pretty(&v)).unwrap();
            }
            let shipped = std::fs::read_to_string(&p).unwrap();
            assert_eq!(
                shipped,
                pretty(&v),
                "{file}: regenerate with UPDATE_EXAMPLES=1"
            );
            // and Zenoh takes it
            zenoh::Config::from_json5(&shipped).unwrap();
        }
    }

    #[test]
    fn a_setup_writes_private_keys_and_refuses_to_overwrite() {
        let dir = tempfile::tempdir().unwrap();
        let out = dir.path().join("s");
        let s = setup(&args(&out)).unwrap();
        assert_eq!(s.vehicles.len(), 1);
        for f in ["ca", ROUTER_NAME, GROUND_NAME, "uav-1"] {
            let pem = std::fs::read_to_string(out.join(format!("{f}.pem"))).unwrap();
            assert!(pem.starts_with("-----BEGIN CERTIFICATE-----"), "{f}");
            #[cfg(unix)]
            {
                use std::os::unix::fs::PermissionsExt;
                let m = std::fs::metadata(out.join(format!("{f}.key"))).unwrap();
                assert_eq!(
                    m.permissions().mode() & 0o077,
                    0,
                    "{f}.key is readable by others"
                );
            }
        }
        let e = setup(&args(&out)).unwrap_err();
        assert!(matches!(e, SecureError::Exists(_)), "{e}");
    }

    #[test]
    fn bad_or_reserved_vehicle_ids_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        for id in ["../x", "", GROUND_NAME, "a b"] {
            let mut a = args(&dir.path().join("s"));
            a.vehicles = vec![id.to_string()];
            let e = setup(&a).unwrap_err();
            assert!(matches!(e, SecureError::Vehicle(..)), "{id}: {e}");
        }
        assert!(
            !dir.path().join("s").exists(),
            "nothing written for a refused setup"
        );
    }
}
