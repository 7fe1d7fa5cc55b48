//! Security of `visync spawn` (design.md §9): a per-run certificate
//! authority, one certificate per agent process, the coordinator and a
//! monitor, mutual TLS on every Zenoh link, and a Zenoh access-control
//! policy generated from the visibility graph.
//!
//! Every session (coordinator and agents) loads the same policy. Zenoh
//! applies it as an interceptor on each of its transports, with the remote
//! end's certificate common name as the subject: *ingress* rules say what a
//! remote may put or declare to us, *egress* rules what we may deliver to
//! it. So a sample on `camera/<i>/<j>` leaves an honest session only towards
//! the process hosting observer i, whatever that process subscribed: the
//! network, not the publisher's courtesy, keeps "an image only to the
//! bodies that see it" ((2.6): body i measures only its neighbours j ∈ N_i).

use anyhow::{bail, Context};
use rcgen::{
    BasicConstraints, CertificateParams, DnType, ExtendedKeyUsagePurpose, IsCa, Issuer, KeyPair,
    KeyUsagePurpose, SignatureAlgorithm, PKCS_ECDSA_P256_SHA256,
};
use serde_json::{json, Value};
use std::collections::BTreeSet;
use std::path::{Path, PathBuf};
use visync_agents::protocol::Keys;
use visync_core::Model;

/// Common name of the coordinator's certificate.
pub const COORDINATOR: &str = "coordinator";
/// Common name of the read-only observer's certificate.
pub const MONITOR: &str = "monitor";
/// Common name of the router's certificate (`visync spawn --router`).
pub const ROUTER: &str = "router";
/// How long a client waits for the router when its session opens: the
/// README recipe starts the coordinator first, then `zenohd`.
const ROUTER_WAIT_MS: i64 = 60_000;

/// Key (and signature) algorithm of every certificate of a run: ECDSA on
/// P-256, which ring computes with dedicated code. rcgen's default became
/// P-384 (generic big-number code in ring): each of the ~100 handshakes of
/// a run then paid ~ms of CPU in its four signature checks (BENCHMARKS.md,
/// "TLS per message and per handshake").
pub const KEY_ALGORITHM: &SignatureAlgorithm = &PKCS_ECDSA_P256_SHA256;

/// Common name of agent process p's certificate.
pub fn agent_name(p: usize) -> String {
    format!("agent-p{p}")
}

/// What one principal may do, as key expressions of the run.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Grants {
    /// Certificate common name.
    pub name: String,
    /// Bodies hosted (agents only).
    pub bodies: Vec<u32>,
    /// Keys it may put.
    pub put: Vec<String>,
    /// Keys it may subscribe to and receive.
    pub read: Vec<String>,
    /// Wildcard subscriptions it may declare beyond `read` (receiving
    /// still needs the exact key in `read`).
    pub declare: Vec<String>,
    /// Liveliness tokens it may declare.
    pub tokens: Vec<String>,
    /// Liveliness tokens it may watch.
    pub watch: Vec<String>,
}

fn sorted(s: BTreeSet<String>) -> Vec<String> {
    s.into_iter().collect()
}

/// The grants of every principal of a run: the agent processes (blocks of
/// body ids, in process order), the coordinator, the monitor.
pub fn grants(model: &Model, keys: &Keys, blocks: &[Vec<u32>]) -> Vec<Grants> {
    let id = |i: usize| model.bodies[i].id;
    let mut out = vec![];
    for (p, block) in blocks.iter().enumerate() {
        let (mut put, mut read) = (BTreeSet::new(), BTreeSet::new());
        let (mut tokens, mut declare) = (BTreeSet::new(), BTreeSet::new());
        for &j in block {
            let Some(jx) = model.bodies.iter().position(|b| b.id == j) else {
                continue;
            };
            // (j, i) ∈ E: i sees j. j renders itself into i's camera from
            // g_wi (its world pose) and publishes camera/<i>/<j>.
            for e in model.edges.iter().filter(|e| e.target == jx) {
                put.insert(keys.camera(id(e.observer), j));
                read.insert(keys.world(id(e.observer)));
            }
            // j sees t: j's pose goes to t, t's image comes into j's camera.
            for e in model.edges.iter().filter(|e| e.observer == jx) {
                put.insert(keys.world(j));
                read.insert(keys.camera(j, id(e.target)));
            }
            // The catch-all camera subscriber of group.rs.
            declare.insert(keys.camera_into(j));
            put.insert(keys.telemetry(j));
            put.insert(keys.ctl(&format!("report/{j}")));
            tokens.insert(keys.alive(&j.to_string()));
        }
        put.insert(keys.telemetry_batch(p as u32));
        put.insert(keys.done(p as u32));
        put.insert(keys.ctl(&format!("pong/{p}")));
        for what in ["start", "stop", "event", "resume", "resend"] {
            read.insert(keys.ctl(what));
        }
        read.insert(keys.ctl(&format!("ping/{p}")));
        out.push(Grants {
            name: agent_name(p),
            bodies: block.clone(),
            put: sorted(put),
            read: sorted(read),
            declare: sorted(declare),
            tokens: sorted(tokens),
            watch: vec![keys.alive(COORDINATOR)],
        });
    }
    out.push(Grants {
        name: COORDINATOR.into(),
        bodies: vec![],
        put: ["start", "stop", "event", "resume", "resend", "ping/*"]
            .iter()
            .map(|w| keys.ctl(w))
            .collect(),
        read: vec![
            keys.telemetry_all(),
            keys.telemetry_batch_all(),
            keys.ctl("report/*"),
            keys.done_all(),
            keys.ctl("pong/*"),
        ],
        declare: vec![],
        tokens: vec![keys.alive(COORDINATOR)],
        watch: vec![keys.alive_all()],
    });
    out.push(Grants {
        name: MONITOR.into(),
        bodies: vec![],
        put: vec![],
        read: vec![format!("visync/{}/**", keys.run)],
        declare: vec![],
        tokens: vec![],
        watch: vec![keys.alive_all()],
    });
    out
}

/// The Zenoh `access_control` section enforcing `grants` (default deny).
pub fn access_control(keys: &Keys, grants: &[Grants]) -> Value {
    let mut rules = vec![];
    let mut subjects = vec![];
    let mut policies = vec![];
    let rule = |id: String, messages: &[&str], flow: &str, keys: &[String]| json!({"id": id, "messages": messages, "flows": [flow], "permission": "allow", "key_exprs": keys});
    for g in grants {
        let n = &g.name;
        let mut ids = vec![];
        let mut add = |suffix: &str, messages: &[&str], flow: &str, k: &[String]| {
            // Zenoh rejects a rule without key expressions.
            if !k.is_empty() {
                let id = format!("{n}-{suffix}");
                rules.push(rule(id.clone(), messages, flow, k));
                ids.push(id);
            }
        };
        // What n may send us.
        add("put", &["put"], "ingress", &g.put);
        add("token", &["liveliness_token"], "ingress", &g.tokens);
        // What n may ask for, and what we may deliver to it.
        let subscribe: Vec<String> = g.read.iter().chain(&g.declare).cloned().collect();
        add("subscribe", &["declare_subscriber"], "ingress", &subscribe);
        add("read", &["put"], "egress", &g.read);
        add(
            "watch",
            &["declare_liveliness_subscriber", "liveliness_query"],
            "ingress",
            &g.watch,
        );
        add("see", &["liveliness_token"], "egress", &g.watch);
        // Our own declarations reach every member of the run: they carry
        // interest in keys, never data.
        add(
            "declarations",
            &[
                "declare_subscriber",
                "declare_liveliness_subscriber",
                "liveliness_query",
            ],
            "egress",
            &[format!("visync/{}/**", keys.run)],
        );
        subjects.push(json!({"id": n, "cert_common_names": [n]}));
        policies.push(json!({"id": n, "rules": ids, "subjects": [n]}));
    }
    json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    })
}

/// A per-run certificate authority and the certificates it issued, as
/// PEM files in one directory (keys readable by their owner only).
pub struct Credentials {
    pub dir: PathBuf,
}

impl Credentials {
    /// A new CA, and one certificate (client and server use, the peers
    /// both listen and connect) per name.
    pub fn issue(dir: &Path, names: &[String]) -> anyhow::Result<Self> {
        std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
        let err = |e: rcgen::Error| anyhow::anyhow!("certificate generation: {e}");
        let mut ca = CertificateParams::new(Vec::<String>::new()).map_err(err)?;
        ca.is_ca = IsCa::Ca(BasicConstraints::Constrained(0));
        ca.distinguished_name
            .push(DnType::CommonName, "visync run CA");
        ca.key_usages = vec![KeyUsagePurpose::KeyCertSign, KeyUsagePurpose::CrlSign];
        let ca_key = KeyPair::generate_for(KEY_ALGORITHM).map_err(err)?;
        let ca_cert = ca.self_signed(&ca_key).map_err(err)?;
        let me = Credentials { dir: dir.into() };
        write(&me.ca(), ca_cert.pem().as_bytes(), false)?;
        let issuer = Issuer::new(ca, ca_key);
        for n in names {
            // Loopback names: agents listen on 127.0.0.1; the identity that
            // counts is the common name, checked by the access control.
            let mut p = CertificateParams::new(vec![
                "localhost".to_string(),
                "127.0.0.1".into(),
                "::1".into(),
            ])
            .map_err(err)?;
            p.distinguished_name.push(DnType::CommonName, n.as_str());
            p.use_authority_key_identifier_extension = true;
            p.key_usages = vec![KeyUsagePurpose::DigitalSignature];
            p.extended_key_usages = vec![
                ExtendedKeyUsagePurpose::ServerAuth,
                ExtendedKeyUsagePurpose::ClientAuth,
            ];
            let key = KeyPair::generate_for(KEY_ALGORITHM).map_err(err)?;
            let cert = p.signed_by(&key, &issuer).map_err(err)?;
            write(&me.cert(n), cert.pem().as_bytes(), false)?;
            write(&me.key(n), key.serialize_pem().as_bytes(), true)?;
        }
        Ok(me)
    }

    pub fn ca(&self) -> PathBuf {
        self.dir.join("ca.pem")
    }
    pub fn cert(&self, name: &str) -> PathBuf {
        self.dir.join(format!("{name}.pem"))
    }
    pub fn key(&self, name: &str) -> PathBuf {
        self.dir.join(format!("{name}.key"))
    }
    /// The Zenoh configuration file of principal `name`.
    pub fn config(&self, name: &str) -> PathBuf {
        self.dir.join(format!("{name}.json5"))
    }

    /// The `transport/link` section: TLS only, mutual authentication
    /// against the run's CA, with `name`'s certificate on both sides.
    pub fn link(&self, name: &str) -> anyhow::Result<Value> {
        let abs = |p: PathBuf| -> anyhow::Result<String> {
            Ok(std::fs::canonicalize(&p)
                .with_context(|| format!("cannot find {}", p.display()))?
                .display()
                .to_string())
        };
        let (cert, key) = (abs(self.cert(name))?, abs(self.key(name))?);
        Ok(json!({
            "protocols": ["tls"],
            "tls": {
                "root_ca_certificate": abs(self.ca())?,
                "listen_certificate": cert,
                "listen_private_key": key,
                "connect_certificate": cert,
                "connect_private_key": key,
                "enable_mtls": true,
                // Peers learn each other's addresses by gossip; an address
                // proves nothing, the CA-signed common name does.
                "verify_name_on_connect": false,
            }
        }))
    }
}

fn write(path: &Path, bytes: &[u8], secret: bool) -> anyhow::Result<()> {
    let mut o = std::fs::OpenOptions::new();
    o.write(true).create(true).truncate(true);
    #[cfg(unix)]
    if secret {
        use std::os::unix::fs::OpenOptionsExt;
        o.mode(0o600);
    }
    #[cfg(not(unix))]
    let _ = secret;
    use std::io::Write;
    o.open(path)
        .and_then(|mut f| f.write_all(bytes))
        .with_context(|| format!("cannot write {}", path.display()))
}

/// A complete peer configuration (JSON, which JSON5 readers accept).
pub fn peer_config(
    link: Value,
    acl: Option<&Value>,
    listen: &[String],
    connect: &[String],
) -> Value {
    let mut c = json!({
        "mode": "peer",
        "listen": {"endpoints": listen},
        "connect": {"endpoints": connect},
        "scouting": {"multicast": {"enabled": false}},
        "transport": {"link": link},
    });
    if let Some(a) = acl {
        c["access_control"] = a.clone();
    }
    c
}

/// A client configuration: every link goes to the router, which enforces
/// the access control (the client carries none: its only remote is the
/// router, which no rule names).
pub fn client_config(link: Value, router: &str) -> Value {
    json!({
        "mode": "client",
        "connect": {
            "endpoints": [router],
            "timeout_ms": ROUTER_WAIT_MS,
            "exit_on_failure": true,
            // A lost router is retried soon and often (Zenoh's default
            // waits 1, 2, 4 s): a restarted one is found well within
            // `--timeout`, which the lost run waits for it.
            "retry": {
                "period_init_ms": 200,
                "period_max_ms": 1000,
                "period_increase_factor": 1.5,
            },
        },
        "scouting": {"multicast": {"enabled": false}},
        "transport": {"link": link},
    })
}

/// The router's configuration: TLS with the router's certificate and the
/// run's access control, enforced on every client's link.
pub fn router_config(link: Value, acl: &Value, listen: &str) -> Value {
    json!({
        "mode": "router",
        "listen": {"endpoints": [listen]},
        "scouting": {"multicast": {"enabled": false}},
        "transport": {"link": link},
        "access_control": acl,
        // zenohd's plugins stay off: the router only routes.
        "plugins_loading": {"enabled": false},
    })
}

/// Where the sessions of a secure run meet.
#[derive(Clone, Copy)]
pub enum Topology<'a> {
    /// The coordinator listens on `listen`; agents are peers that connect
    /// to `connect` and then to each other (each enforcing the rules).
    Peers {
        listen: &'a [String],
        connect: &'a str,
    },
    /// Everyone is a client of the router at this endpoint.
    Router(&'a str),
}

/// Issue a run's credentials into `dir` and write the Zenoh configuration
/// of every principal there (`<name>.json5`, and `router.json5` for a
/// router topology; the monitor's also to `monitor_out`). Returns the
/// coordinator's configuration and each agent process's file.
pub fn configure(
    dir: &Path,
    model: &Model,
    keys: &Keys,
    principals: &[Vec<u32>],
    topology: Topology<'_>,
    monitor_out: Option<&Path>,
) -> anyhow::Result<(zenoh::Config, Vec<Option<PathBuf>>)> {
    let mut names: Vec<String> = (0..principals.len())
        .map(agent_name)
        .chain([COORDINATOR.into(), MONITOR.into()])
        .collect();
    if let Topology::Router(r) = topology {
        check_tls_endpoints("--router", &[r.to_string()])?;
        names.push(ROUTER.into());
    }
    let cred = Credentials::issue(dir, &names)?;
    let grants = grants(model, keys, principals);
    let acl = access_control(keys, &grants);
    let config_of = |name: &str| -> anyhow::Result<Value> {
        let link = cred.link(name)?;
        Ok(match topology {
            Topology::Router(r) => client_config(link, r),
            // The coordinator listens; the others listen on a free port
            // too: peers gossip addresses and connect directly (a peer
            // does not forward between two other peers).
            Topology::Peers { listen, .. } if name == COORDINATOR => {
                peer_config(link, Some(&acl), listen, &[])
            }
            Topology::Peers { connect, .. } => peer_config(
                link,
                // The monitor is read-only by the others' rules.
                (name != MONITOR).then_some(&acl),
                &["tls/127.0.0.1:0".into()],
                &[connect.to_string()],
            ),
        })
    };
    if let Topology::Router(r) = topology {
        // The router listens where everyone connects.
        let path = cred.config(ROUTER);
        write_config(&path, &router_config(cred.link(ROUTER)?, &acl, r))?;
        eprintln!(
            "visync spawn: waiting for the router at {r}: zenohd -c {}",
            path.display()
        );
    }
    let own = config_of(COORDINATOR)?;
    write_config(&cred.config(COORDINATOR), &own)?;
    let mut files = vec![];
    for p in 0..principals.len() {
        let name = agent_name(p);
        let f = cred.config(&name);
        write_config(&f, &config_of(&name)?)?;
        files.push(Some(f));
    }
    let monitor = config_of(MONITOR)?;
    write_config(&cred.config(MONITOR), &monitor)?;
    if let Some(m) = monitor_out {
        write_config(m, &monitor)?;
    }
    let text = serde_json::to_string(&own)?;
    let c = visync_agents::net::config_from_text(&text).context("generated Zenoh configuration")?;
    Ok((c, files))
}

/// Through a router every liveliness token goes with it: when tokens are
/// lost and the coordinator's own link to the router is gone too, the
/// router is what was lost, not the agent whose token went first.
pub async fn router_lost(session: &zenoh::Session, router: Option<&str>) -> Option<String> {
    let r = router?;
    let mut routers = session.info().routers_zid().await;
    routers
        .next()
        .is_none()
        .then(|| format!("lost the router at {r} (every link of the run goes through it)"))
}

/// Write a configuration file.
pub fn write_config(path: &Path, config: &Value) -> anyhow::Result<()> {
    let text = serde_json::to_string_pretty(config).expect("JSON values serialise");
    write(path, text.as_bytes(), false)
}

/// Endpoints of a secure run must be TLS ones.
pub fn check_tls_endpoints(flag: &str, endpoints: &[String]) -> anyhow::Result<()> {
    if let Some(e) = endpoints.iter().find(|e| !e.starts_with("tls/")) {
        bail!("{flag} = {e}: a secure run listens on tls/HOST:PORT endpoints only (or pass --insecure for plain TCP)");
    }
    Ok(())
}

/// `visync acl`: print the generated access-control rules of a run.
#[derive(clap::Args, Debug, Clone)]
pub struct AclArgs {
    /// Scenario file (TOML).
    pub scenario: PathBuf,
    /// Agent processes, as `visync spawn --processes` (0 = the layout
    /// offered to agents started by hand).
    #[arg(long, conflicts_with = "partition")]
    pub processes: Option<usize>,
    /// Agent processes by their bodies, as `visync spawn --partition`.
    #[arg(long)]
    pub partition: Option<String>,
    /// Run id (the rules name the run's keys).
    #[arg(long, default_value = "visync")]
    pub run_id: String,
}

pub fn acl_main(args: AclArgs) -> anyhow::Result<std::process::ExitCode> {
    crate::spawn::check_run_id(&args.run_id)?;
    let model = crate::run::load_model(&args.scenario)?;
    let blocks = crate::layout::layout(&model, args.processes, args.partition.as_deref())?;
    let blocks = crate::layout::principals(&model, &blocks);
    let keys = Keys::new(&args.run_id);
    let g = grants(&model, &keys, &blocks);
    let out = json!({
        "principals": g,
        "access_control": access_control(&keys, &g),
    });
    println!(
        "{}",
        serde_json::to_string_pretty(&out).expect("JSON values serialise")
    );
    Ok(std::process::ExitCode::SUCCESS)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn model() -> Model {
        let p = concat!(env!("CARGO_MANIFEST_DIR"), "/../models/ch4_pose.toml");
        let text = std::fs::read_to_string(p).unwrap();
        Model::from_toml(&text, p).unwrap()
    }

    #[test]
    fn grants_follow_the_visibility_graph() {
        // ch4: 2 sees 1, 3 sees 2, 4 sees 2, 5 sees 3.
        let keys = Keys::new("r");
        let blocks: Vec<Vec<u32>> = (1..=5).map(|i| vec![i]).collect();
        let g = grants(&model(), &keys, &blocks);
        let of = |b: u32| g.iter().find(|g| g.bodies == [b]).unwrap();
        let k = |s: &str| format!("visync/r/{s}");
        // Body 2 is seen by 3 and 4: it sends them its image; it sees 1.
        let two = of(2);
        for key in ["camera/3/2", "camera/4/2", "world/2", "telemetry/2"] {
            assert!(two.put.contains(&k(key)), "{key}");
        }
        assert!(!two.put.contains(&k("camera/2/1")));
        assert!(two.read.contains(&k("camera/2/1")));
        assert!(two.read.contains(&k("world/3")) && two.read.contains(&k("world/4")));
        // Body 4 sees only 2: no other camera key reaches it, it puts no image.
        let four = of(4);
        let cams: Vec<&String> = four.read.iter().filter(|r| r.contains("camera")).collect();
        assert_eq!(cams, [&k("camera/4/2")]);
        assert!(!four.put.iter().any(|p| p.contains("camera")));
        assert!(!four
            .put
            .iter()
            .any(|p| p.contains("ctl/st") || p.contains("ctl/event")));
        // The leader 1 sees nobody: no world pose of it is sent.
        assert!(!of(1).put.contains(&k("world/1")));
        // Only the coordinator puts ctl/start|stop|event; the monitor nothing.
        let starters: Vec<&str> = g
            .iter()
            .filter(|g| g.put.contains(&k("ctl/start")) || g.put.contains(&k("ctl/stop")))
            .map(|g| g.name.as_str())
            .collect();
        assert_eq!(starters, [COORDINATOR]);
        assert!(g.iter().find(|g| g.name == MONITOR).unwrap().put.is_empty());
        let acl = access_control(&keys, &g);
        assert_eq!(acl["default_permission"], "deny");
        // Zenoh accepts it as is.
        let mut c = zenoh::Config::default();
        c.insert_json5("access_control", &acl.to_string()).unwrap();
    }

    #[test]
    fn a_router_topology_puts_the_rules_on_the_router_only() {
        let d = std::env::temp_dir().join(format!("visync-router-{}", std::process::id()));
        let keys = Keys::new("r");
        let blocks: Vec<Vec<u32>> = vec![vec![1, 2], vec![3, 4, 5]];
        let ep = "tls/127.0.0.1:7447";
        let (own, files) =
            configure(&d, &model(), &keys, &blocks, Topology::Router(ep), None).unwrap();
        assert_eq!(files.len(), 2);
        let read = |p: &Path| -> Value {
            serde_json::from_str(&std::fs::read_to_string(p).unwrap()).unwrap()
        };
        let router = read(&d.join("router.json5"));
        assert_eq!(router["mode"], "router");
        assert_eq!(router["listen"]["endpoints"], json!([ep]));
        let rules = access_control(&keys, &grants(&model(), &keys, &blocks));
        assert_eq!(router["access_control"], rules);
        // Zenoh (hence zenohd -c) loads it as is.
        zenoh::Config::from_file(d.join("router.json5")).unwrap();
        for f in files.iter().flatten().chain([&d.join("coordinator.json5")]) {
            let c = read(f);
            assert_eq!(c["mode"], "client", "{}", f.display());
            assert_eq!(c["connect"]["endpoints"], json!([ep]));
            assert!(c.get("access_control").is_none(), "{}", f.display());
            assert!(c.get("listen").is_none(), "{}", f.display());
        }
        assert_eq!(own.get_json("mode").unwrap(), "\"client\"");
        // Peers: every agent and the coordinator carry the rules, no router file.
        let p = d.join("peers");
        let peers = Topology::Peers {
            listen: &[ep.to_string()],
            connect: ep,
        };
        let (_, files) = configure(&p, &model(), &keys, &blocks, peers, None).unwrap();
        assert!(!p.join("router.json5").exists());
        for f in files.iter().flatten() {
            assert_eq!(read(f)["access_control"], rules);
        }
        let _ = std::fs::remove_dir_all(&d);
    }

    #[test]
    fn certificates_carry_the_names() {
        let d = std::env::temp_dir().join(format!("visync-cred-{}", std::process::id()));
        let c = Credentials::issue(&d, &["agent-p0".into()]).unwrap();
        let pem = std::fs::read_to_string(c.cert("agent-p0")).unwrap();
        assert!(pem.starts_with("-----BEGIN CERTIFICATE-----"));
        let key = std::fs::read_to_string(c.key("agent-p0")).unwrap();
        assert!(key.contains("PRIVATE KEY"));
        // P-256, not rcgen's default P-384 (handshake cost, KEY_ALGORITHM).
        let pair = KeyPair::from_pem(&key).unwrap();
        assert_eq!(pair.algorithm(), &PKCS_ECDSA_P256_SHA256);
        #[cfg(unix)]
        {
            use std::os::unix::fs::PermissionsExt;
            let mode = std::fs::metadata(c.key("agent-p0"))
                .unwrap()
                .permissions()
                .mode();
            assert_eq!(mode & 0o077, 0, "private key readable by others");
        }
        let link = c.link("agent-p0").unwrap();
        let mut z = zenoh::Config::default();
        z.insert_json5("transport/link", &link.to_string()).unwrap();
        let _ = std::fs::remove_dir_all(&d);
    }
}

/// `visync_agents::net::config_from_text` on configurations shaped like
/// the ones `configure` writes (it reads them back in every process).
#[cfg(test)]
mod config_reading {
    use visync_agents::net::config_from_text;
    use zenoh::Config;

    /// A secure run's configuration in miniature: TLS link, access control.
    fn secure_json(extra: serde_json::Value) -> String {
        let mut c = serde_json::json!({
            "mode": "peer",
            "listen": {"endpoints": ["tls/127.0.0.1:0"]},
            "scouting": {"multicast": {"enabled": false}},
            "transport": {"link": {"protocols": ["tls"], "tls": {"enable_mtls": true}}},
            "access_control": {
                "enabled": true,
                "default_permission": "deny",
                "rules": [{"id": "r", "messages": ["put"], "flows": ["ingress"],
                           "permission": "allow", "key_exprs": ["run/a/**"]}],
                "subjects": [{"id": "s", "cert_common_names": ["agent-p0"]}],
                "policies": [{"id": "p", "rules": ["r"], "subjects": ["s"]}],
            },
        });
        if let (Some(c), serde_json::Value::Object(e)) = (c.as_object_mut(), extra) {
            c.extend(e);
        }
        c.to_string()
    }

    fn as_json(c: &Config) -> serde_json::Value {
        serde_json::to_value(c).expect("a configuration serialises")
    }

    #[test]
    fn fast_path_reads_what_zenohs_reader_reads() {
        let text = secure_json(serde_json::json!({}));
        let ours = as_json(&config_from_text(&text).unwrap());
        let zenoh = as_json(&Config::from_json5(&text).unwrap());
        assert_eq!(ours, zenoh);
        assert_eq!(
            ours["access_control"]["rules"][0]["key_exprs"][0],
            "run/a/**"
        );
        assert_eq!(
            ours["listen"]["endpoints"],
            serde_json::json!(["tls/127.0.0.1:0"])
        );
    }

    #[test]
    fn fast_path_keeps_zenohs_validation() {
        // Zenoh rejects a password without a user after deserialising; the
        // derived deserialiser alone would accept it.
        let bad = serde_json::json!({"transport": {"auth": {"usrpwd": {"password": "x"}}}});
        let text = secure_json(bad);
        assert!(Config::from_json5(&text).is_err());
        assert!(config_from_text(&text).is_err());
        // An unknown key is an error on both paths too.
        let text = secure_json(serde_json::json!({"no_such_key": 1}));
        assert!(Config::from_json5(&text).is_err());
        assert!(config_from_text(&text).is_err());
    }

    #[test]
    fn json5_text_still_reads() {
        let text = "{ // a hand-written file\n mode: 'peer', scouting: { multicast: { enabled: false } } }";
        let c = config_from_text(text).unwrap();
        assert_eq!(as_json(&c)["mode"], "peer");
        assert!(config_from_text("{ mode: ").is_err());
    }
}
