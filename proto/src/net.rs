//! The Zenoh session settings every dha process uses, as data: which mode, which endpoints,
//! credentials, TLS files and the coordinator's access-control list. The coordinator, the
//! workers and the command-line clients turn these into a `zenoh::Config` with
//! `insert_json5(key, value)` for each pair of [`NetSettings::json5_pairs`]; nothing here
//! touches the network.
//!
//! Deterministic sessions (PITFALLS): scouting is off, endpoints are explicit, clients wait for
//! their router forever and retry with a capped backoff.

use serde_json::{Value, json};

use crate::keys::Keys;

/// What a session is in the Zenoh network.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Mode {
    /// The coordinator's embedded router: workers and clients connect to it.
    Router,
    /// A worker or a command-line client of a router.
    Client,
}

impl Mode {
    pub fn as_str(self) -> &'static str {
        match self {
            Mode::Router => "router",
            Mode::Client => "client",
        }
    }
}

/// Files of a TLS setup (PEM). Endpoints must then be `tls/HOST:PORT`.
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct TlsFiles {
    /// CA certificate that signed the router's certificate (clients) or the clients'
    /// certificates (a router with mutual TLS).
    pub ca: Option<String>,
    /// This side's certificate: the listening certificate of a router.
    pub cert: Option<String>,
    /// The private key of `cert`.
    pub key: Option<String>,
}

/// Who may do what through the coordinator's router. Deny by default: only the worker user may
/// say hello, lease, renew, upload models and checkpoints, fetch checkpoints, deliver, publish metrics and hold a worker liveliness token; only the
/// client user may submit, ask for status, cancel and retry.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct AccessPolicy {
    pub worker_user: String,
    pub client_user: String,
    /// The coordinator's own user, when it is a client of a separate router (zenohd) that
    /// enforces this list: it may do anything under `dha/<namespace>`.
    pub coordinator_user: Option<String>,
}

/// Everything that shapes one session's configuration.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct NetSettings {
    pub mode: Mode,
    /// Endpoints to listen on (`tcp/0.0.0.0:7447`); routers only.
    pub listen: Vec<String>,
    /// Endpoints to connect to (`tcp/HOST:7447`).
    pub connect: Vec<String>,
    /// Username and password this session authenticates with.
    pub credentials: Option<(String, String)>,
    /// A `user:password`-per-line file of the users a router accepts.
    pub users_file: Option<String>,
    pub tls: Option<TlsFiles>,
    /// Access control, enforced by a router.
    pub access: Option<AccessPolicy>,
    /// A client waits for its router this long before giving up; `None`: forever (workers).
    pub connect_timeout_ms: Option<u64>,
    /// Whether to override endpoints and scouting that a user-given config file sets. When
    /// false (a `--zenoh-config` file is in use), only non-empty endpoint lists are applied.
    pub deterministic: bool,
}

impl NetSettings {
    pub fn new(mode: Mode) -> NetSettings {
        NetSettings {
            mode,
            listen: Vec::new(),
            connect: Vec::new(),
            credentials: None,
            users_file: None,
            tls: None,
            access: None,
            connect_timeout_ms: None,
            deterministic: true,
        }
    }

    /// `(key, JSON5 value)` pairs to insert into a `zenoh::Config`, in order. Whole objects are
    /// inserted where a section may be unset (setting a sub-key of an unset section fails).
    pub fn json5_pairs(&self, keys: &Keys) -> Vec<(String, String)> {
        let mut out: Vec<(String, String)> = Vec::new();
        let mut put = |k: &str, v: Value| out.push((k.to_owned(), v.to_string()));
        put("mode", json!(self.mode.as_str()));
        if self.deterministic {
            put("scouting/multicast/enabled", json!(false));
            put("scouting/delay", json!(0));
            put("scouting/gossip/enabled", json!(false));
        }
        if self.deterministic || !self.listen.is_empty() {
            put("listen/endpoints", json!(self.listen));
        }
        if self.deterministic || !self.connect.is_empty() {
            put("connect/endpoints", json!(self.connect));
        }
        if !self.connect.is_empty() {
            let timeout = self.connect_timeout_ms.map_or(-1, |t| t as i64);
            put("connect/timeout_ms", json!(timeout));
            put("connect/exit_on_failure", json!(self.connect_timeout_ms.is_some()));
            put("connect/retry", json!({"period_init_ms": 100, "period_max_ms": 2000, "period_increase_factor": 2}));
        }
        if self.credentials.is_some() || self.users_file.is_some() {
            let (user, password) = match &self.credentials {
                Some((u, p)) => (json!(u), json!(p)),
                None => (Value::Null, Value::Null),
            };
            put(
                "transport/auth/usrpwd",
                json!({"user": user, "password": password, "dictionary_file": self.users_file}),
            );
        }
        if let Some(tls) = &self.tls {
            let mut obj = serde_json::Map::new();
            if let Some(ca) = &tls.ca {
                obj.insert("root_ca_certificate".into(), json!(ca));
            }
            if let Some(cert) = &tls.cert {
                obj.insert("listen_certificate".into(), json!(cert));
            }
            if let Some(key) = &tls.key {
                obj.insert("listen_private_key".into(), json!(key));
            }
            for (k, v) in obj {
                put(&format!("transport/link/tls/{k}"), v);
            }
        }
        if let Some(policy) = &self.access {
            put("access_control", access_control(keys, policy));
        }
        out
    }
}

/// The coordinator router's access-control list for one namespace (deny by default).
pub fn access_control(keys: &Keys, policy: &AccessPolicy) -> Value {
    let worker_queries = [
        keys.hello(),
        keys.lease(),
        keys.renew(),
        keys.upload(),
        keys.checkpoint(),
        keys.fetch(),
        keys.discard(),
        keys.deliver(),
    ];
    let client_queries = [keys.submit(), keys.status(), keys.cancel(), keys.retry()];
    let mut acl = json!({
        "enabled": true,
        "default_permission": "deny",
        "rules": [
            {"id": "worker_queries", "permission": "allow", "flows": ["ingress"],
             "messages": ["query"], "key_exprs": worker_queries},
            {"id": "worker_replies", "permission": "allow", "flows": ["egress"],
             "messages": ["reply", "declare_queryable"], "key_exprs": worker_queries},
            {"id": "worker_metrics", "permission": "allow", "flows": ["ingress"],
             "messages": ["put"], "key_exprs": [keys.all_metrics()]},
            {"id": "worker_metrics_interest", "permission": "allow", "flows": ["egress"],
             "messages": ["declare_subscriber"], "key_exprs": [keys.all_metrics()]},
            {"id": "worker_token", "permission": "allow", "flows": ["ingress"],
             "messages": ["liveliness_token"], "key_exprs": [keys.workers_alive()]},
            {"id": "client_queries", "permission": "allow", "flows": ["ingress"],
             "messages": ["query"], "key_exprs": client_queries},
            {"id": "client_replies", "permission": "allow", "flows": ["egress"],
             "messages": ["reply", "declare_queryable"], "key_exprs": client_queries},
        ],
        "subjects": [
            {"id": "workers", "usernames": [policy.worker_user]},
            {"id": "clients", "usernames": [policy.client_user]},
        ],
        "policies": [
            {"id": "workers", "subjects": ["workers"],
             "rules": ["worker_queries", "worker_replies", "worker_metrics",
                       "worker_metrics_interest", "worker_token"]},
            {"id": "clients", "subjects": ["clients"],
             "rules": ["client_queries", "client_replies"]},
        ],
    });
    if let Some(user) = &policy.coordinator_user {
        let all = format!("{}/**", keys.prefix());
        let push = |acl: &mut Value, key: &str, item: Value| {
            if let Some(list) = acl[key].as_array_mut() {
                list.push(item);
            }
        };
        push(
            &mut acl,
            "rules",
            json!({"id": "coordinator_all", "permission": "allow",
            "flows": ["ingress", "egress"],
            "messages": ["put", "delete", "declare_subscriber", "query", "reply",
                         "declare_queryable", "liveliness_token", "liveliness_query",
                         "declare_liveliness_subscriber"],
            "key_exprs": [all]}),
        );
        push(&mut acl, "subjects", json!({"id": "coordinator", "usernames": [user]}));
        push(
            &mut acl,
            "policies",
            json!({"id": "coordinator", "subjects": ["coordinator"],
            "rules": ["coordinator_all"]}),
        );
    }
    acl
}

/// Reads a credentials file: its first non-empty, non-comment line is `user:password`.
pub fn parse_credentials(text: &str) -> Option<(String, String)> {
    let line = text.lines().map(str::trim).find(|l| !l.is_empty() && !l.starts_with('#'))?;
    let (user, password) = line.split_once(':')?;
    (!user.is_empty() && !password.is_empty()).then(|| (user.to_owned(), password.to_owned()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn client_waits_forever_and_router_listens() {
        let keys = Keys::new("t").unwrap();
        let mut s = NetSettings::new(Mode::Client);
        s.connect = vec!["tcp/127.0.0.1:7447".into()];
        let pairs = s.json5_pairs(&keys);
        let get = |k: &str| pairs.iter().find(|(key, _)| key == k).map(|(_, v)| v.clone());
        assert_eq!(get("mode").as_deref(), Some("\"client\""));
        assert_eq!(get("connect/timeout_ms").as_deref(), Some("-1"));
        assert_eq!(get("scouting/multicast/enabled").as_deref(), Some("false"));
        assert!(get("access_control").is_none());

        let mut r = NetSettings::new(Mode::Router);
        r.listen = vec!["tcp/127.0.0.1:0".into()];
        r.users_file = Some("/x/users".into());
        r.access =
            Some(AccessPolicy { worker_user: "w".into(), client_user: "c".into(), coordinator_user: Some("k".into()) });
        let pairs = r.json5_pairs(&keys);
        let acl = pairs.iter().find(|(k, _)| k == "access_control").unwrap();
        let acl: Value = serde_json::from_str(&acl.1).unwrap();
        assert_eq!(acl["default_permission"], "deny");
        assert_eq!(acl["subjects"][0]["usernames"][0], "w");
        assert!(acl.to_string().contains("dha/t/coord/lease"));
        assert_eq!(acl["policies"][2]["subjects"][0], "coordinator");
        assert_eq!(acl["rules"][7]["key_exprs"][0], "dha/t/**");
        let auth = pairs.iter().find(|(k, _)| k == "transport/auth/usrpwd").unwrap();
        assert!(auth.1.contains("/x/users"));
    }

    #[test]
    fn credentials_files() {
        assert_eq!(parse_credentials("# who\n\nworker:s3cret\n"), Some(("worker".into(), "s3cret".into())));
        assert_eq!(parse_credentials("nopassword"), None);
        assert_eq!(parse_credentials(":x"), None);
    }
}
