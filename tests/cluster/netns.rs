//! Hosts as network namespaces: one namespace per host, each with a veth pair whose other end
//! sits on a bridge in a "switch" namespace of its own, so nothing is added to the machine's
//! own network stack. Every host gets an address in 198.18.0.0/15 (the range reserved for
//! network benchmarks) and its own loopback. Everything is removed on drop, also when the test
//! panics. Names carry the test's tag and the process id, so tests can run in parallel.

use std::process::Command;
use std::sync::atomic::{AtomicU32, Ordering};

/// Runs `ip ARGS`; panics with the command and its error output on failure.
pub fn ip(args: &[&str]) {
    let out = Command::new("ip").args(args).output().unwrap_or_else(|e| panic!("cannot run `ip`: {e}"));
    assert!(out.status.success(), "`ip {}` failed: {}", args.join(" "), String::from_utf8_lossy(&out.stderr).trim());
}

/// One host: a network namespace with `eth0` on the bridge.
#[derive(Debug, Clone)]
pub struct Host {
    pub name: String,
    /// The namespace's name (`ip netns exec NS ...`).
    pub ns: String,
    /// The host's IPv4 address on the bridge.
    pub addr: String,
    /// The switch-side end of its veth pair.
    port: String,
}

/// A set of hosts on one bridge.
pub struct Net {
    switch: String,
    hosts: Vec<Host>,
}

static NEXT: AtomicU32 = AtomicU32::new(0);

/// Fails the test with a message that says what is needed, when namespaces cannot be made.
pub fn require_root() {
    let uid = Command::new("id").arg("-u").output().map(|o| String::from_utf8_lossy(&o.stdout).trim().to_owned());
    let root = uid.is_ok_and(|u| u == "0");
    assert!(
        root,
        "the cluster tests create network namespaces, veth pairs and a bridge and need root \
         (CAP_NET_ADMIN): run them as root, e.g. `sudo -E cargo nextest run --workspace --features \
         dha/cluster-tests --test cluster`; the README's test command does not include them"
    );
}

/// Removes the namespaces of earlier test processes that are gone (a test killed by a
/// timeout runs no destructor), with any process still inside them.
fn remove_stale() {
    let out = Command::new("ip").args(["netns", "list"]).output().map(|o| o.stdout).unwrap_or_default();
    for name in String::from_utf8_lossy(&out).lines().filter_map(|l| l.split_whitespace().next()) {
        // dha-<tag>-<pid>-<n>-<host>
        let parts: Vec<&str> = name.split('-').collect();
        let Some(pid) = (parts.len() == 5 && parts[0] == "dha").then(|| parts[2].parse::<u32>().ok()).flatten() else {
            continue;
        };
        if std::path::Path::new(&format!("/proc/{pid}")).exists() {
            continue;
        }
        let pids = Command::new("ip").args(["netns", "pids", name]).output().map(|o| o.stdout).unwrap_or_default();
        for p in String::from_utf8_lossy(&pids).split_whitespace() {
            let _ = Command::new("kill").args(["-KILL", p]).output();
        }
        let _ = Command::new("ip").args(["netns", "del", name]).output();
    }
}

impl Net {
    /// Creates the switch and one namespace per name in `hosts` (short names: `c`, `r`, `a`).
    pub fn new(tag: &str, hosts: &[&str]) -> Net {
        require_root();
        assert!(!tag.contains('-') && hosts.iter().all(|h| !h.contains('-')), "tags and host names without '-'");
        remove_stale();
        let n = NEXT.fetch_add(1, Ordering::SeqCst);
        let base = format!("dha-{tag}-{}-{n}", std::process::id());
        let switch = format!("{base}-sw");
        let mut net = Net { switch: switch.clone(), hosts: Vec::new() };
        let made = Command::new("ip").args(["netns", "add", &switch]).output();
        match made {
            Ok(o) if o.status.success() => {}
            Ok(o) => panic!(
                "cannot create the network namespace {switch}: {} (the cluster tests need root and \
                 a kernel with network namespaces)",
                String::from_utf8_lossy(&o.stderr).trim()
            ),
            Err(e) => panic!("cannot run `ip` (install iproute2): {e}"),
        }
        ip(&["-n", &switch, "link", "set", "lo", "up"]);
        ip(&["-n", &switch, "link", "add", "br0", "type", "bridge"]);
        ip(&["-n", &switch, "link", "set", "br0", "up"]);
        // 198.18.0.0/15: the third octet tells the nets of one test apart in logs.
        let subnet = 1 + n % 250;
        for (i, name) in hosts.iter().enumerate() {
            let ns = format!("{base}-{name}");
            let port = format!("v-{name}");
            assert!(port.len() <= 15, "host name {name} too long for an interface name");
            let addr = format!("198.18.{subnet}.{}", i + 2);
            // Registered before it exists, so a failure below still removes it.
            net.hosts.push(Host { name: (*name).to_owned(), ns: ns.clone(), addr: addr.clone(), port: port.clone() });
            ip(&["netns", "add", &ns]);
            ip(&["-n", &ns, "link", "set", "lo", "up"]);
            ip(&["-n", &ns, "link", "add", "eth0", "type", "veth", "peer", "name", &port, "netns", &switch]);
            ip(&["-n", &ns, "addr", "add", &format!("{addr}/24"), "dev", "eth0"]);
            ip(&["-n", &ns, "link", "set", "eth0", "up"]);
            ip(&["-n", &switch, "link", "set", &port, "master", "br0"]);
            ip(&["-n", &switch, "link", "set", &port, "up"]);
        }
        net
    }

    pub fn host(&self, name: &str) -> &Host {
        self.hosts.iter().find(|h| h.name == name).unwrap_or_else(|| panic!("no host {name}"))
    }

    /// Takes `host`'s link down at the switch: its packets go nowhere until [`Net::heal`].
    pub fn partition(&self, host: &str) {
        let h = self.host(host);
        ip(&["-n", &self.switch, "link", "set", &h.port, "down"]);
    }

    pub fn heal(&self, host: &str) {
        let h = self.host(host);
        ip(&["-n", &self.switch, "link", "set", &h.port, "up"]);
    }
}

impl Host {
    /// A command that runs `program` inside this host's namespace.
    pub fn command(&self, program: &str) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", &self.ns, program]);
        c
    }
}

impl Drop for Net {
    fn drop(&mut self) {
        // Processes must be gone by now (they are dropped first); removing the switch
        // namespace destroys the bridge and the switch ends of the veth pairs, and with them
        // the hosts' ends.
        for h in &self.hosts {
            let _ = Command::new("ip").args(["netns", "del", &h.ns]).output();
        }
        let _ = Command::new("ip").args(["netns", "del", &self.switch]).output();
    }
}

/// Names of this harness's namespaces still present (for the cleanup check).
pub fn leftover_namespaces(tag: &str) -> Vec<String> {
    let out = Command::new("ip").args(["netns", "list"]).output().map(|o| o.stdout).unwrap_or_default();
    let prefix = format!("dha-{tag}-{}-", std::process::id());
    String::from_utf8_lossy(&out)
        .lines()
        .filter_map(|l| l.split_whitespace().next())
        .filter(|n| n.starts_with(&prefix))
        .map(str::to_owned)
        .collect()
}

#[test]
fn namespaces_are_removed_also_when_a_test_fails() {
    let made = std::panic::catch_unwind(|| {
        let net = Net::new("cleanup", &["x", "y"]);
        assert_eq!(leftover_namespaces("cleanup").len(), 3);
        // Hosts reach each other over the bridge: a closed port answers "refused" at once.
        let y = net.host("y").addr.clone();
        let probe = format!("exec 3<>/dev/tcp/{y}/9");
        let out = net.host("x").command("timeout").args(["5", "bash", "-c", &probe]).output().unwrap();
        assert!(String::from_utf8_lossy(&out.stderr).contains("refused"), "{out:?}");
        panic!("failing on purpose");
    });
    assert!(made.is_err());
    assert_eq!(leftover_namespaces("cleanup"), Vec::<String>::new());
    // A namespace left by a test process that was killed (no destructor ran) goes with the
    // next harness start.
    let mut gone = Command::new("true").spawn().unwrap();
    let dead = gone.id();
    gone.wait().unwrap();
    let stale = format!("dha-stale-{dead}-0-x");
    ip(&["netns", "add", &stale]);
    drop(Net::new("cleanup", &["x"]));
    let out = Command::new("ip").args(["netns", "list"]).output().unwrap().stdout;
    assert!(!String::from_utf8_lossy(&out).contains(&stale), "{stale} is still there");
}
