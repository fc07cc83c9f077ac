//! The cluster scenarios: a coordinator, a zenohd router and workers on separate hosts
//! (network namespaces), with TLS and credentials, a partition, a router crash and a faulty
//! link. Each one checks exactly-once completion, results bit-identical to the same sweep run
//! on loopback, and every metric point of each surviving attempt stored.

use std::fs;
use std::time::{Duration, Instant};

use dha_db::AttemptOutcome;

use crate::harness::*;
use crate::proxy::Proxy;

/// Hosts c (coordinator), r (router), a and b (workers).
const HOSTS: &[&str] = &["c", "r", "a", "b"];

/// A router on r made from `--print-zenoh-config`, the coordinator on c as its client.
fn routed_site(tag: &str, coordinator_args: &[&str]) -> (Site, String) {
    let mut s = Site::new(tag, HOSTS);
    let endpoint = format!("tcp/{}:7447", s.host("r").addr);
    let config = print_zenoh_config(&s, &["--listen", &endpoint]);
    start_zenohd(&mut s, "r", &config);
    let mut args = vec!["--connect", endpoint.as_str()];
    args.extend_from_slice(coordinator_args);
    s.coordinator("c", &args);
    wait_for("the coordinator's database", Duration::from_secs(30), || s.db.exists());
    (s, endpoint)
}

fn launch(s: &Site, host: &str, name: &str, src: &str, connect: &str, extra: &[&str]) -> std::process::Output {
    let sweep = s.write(&format!("{name}.toml"), src);
    let mut args = vec![sweep.to_str().unwrap(), "--connect", connect, "--timeout", "30"];
    args.extend_from_slice(extra);
    let out = s.client(host, "launch", &args);
    assert!(out.status.success(), "launch from {host}: {}", String::from_utf8_lossy(&out.stderr));
    out
}

fn worker_ids_of_results(s: &Site, sweep: &str) -> std::collections::BTreeSet<String> {
    s.jobs(sweep).into_iter().filter_map(|j| j.worker_id).collect()
}

#[test]
fn a_coordinator_and_workers_on_separate_hosts_meet_through_zenohd() {
    let src = tiny_sweep("routed", 4);
    let reference = loopback_reference("routed", &src);
    let (mut s, endpoint) = routed_site("router", &["--lease-secs", "10"]);
    s.worker("a", "wa", &["--connect", &endpoint, "--slots", "1"]);
    s.worker("b", "wb", &["--connect", &endpoint, "--slots", "1"]);
    // Submitted from a worker host ("from anywhere"), waiting for the end.
    let out = launch(&s, "a", "routed", &src, &endpoint, &["--wait"]);
    assert!(String::from_utf8_lossy(&out.stdout).contains("8 jobs added"));
    assert_exactly_once_and_identical(&s, "routed", &reference);
    assert_eq!(worker_ids_of_results(&s, "routed"), ["wa", "wb"].map(String::from).into());
    let status = s.client("b", "status", &["--connect", &endpoint]);
    assert!(status.status.success(), "{}", String::from_utf8_lossy(&status.stderr));
    let text = String::from_utf8_lossy(&status.stdout);
    assert!(text.contains("routed") && text.contains("wa") && text.contains("wb"), "{text}");
    // The coordinator listens nowhere (it is a client of the router): nothing answers on its
    // host, everything goes through r.
    let direct = s.client("a", "status", &["--connect", &format!("tcp/{}:7447", s.host("c").addr), "--timeout", "2"]);
    assert!(!direct.status.success());
}

#[test]
fn the_readme_recipe_a_login_node_coordinator_with_workers_attached_from_anywhere() {
    // "On a cluster": the coordinator's embedded router on host c with users, workers on a and
    // b with DHA_USER/DHA_PASSWORD, a client on b, an extra worker on d attached mid-sweep.
    let src = tiny_sweep("login", 6);
    let reference = loopback_reference("login", &src);
    let mut s = Site::new("login", &["c", "a", "b", "d"]);
    let users = s.write("users.txt", "worker:w-secret\nclient:c-secret\n");
    let client_cred = s.write("client.cred", "client:c-secret\n").display().to_string();
    s.coordinator("c", &["--listen", "tcp/0.0.0.0:7447", "--users", users.to_str().unwrap(), "--lease-secs", "10"]);
    wait_listening(&s, "c", 7447);
    let endpoint = format!("tcp/{}:7447", s.host("c").addr);
    let env = [("DHA_USER", "worker"), ("DHA_PASSWORD", "w-secret")];
    s.worker_env("a", "wa", &["--connect", &endpoint, "--slots", "1"], &env);
    s.worker_env("b", "wb", &["--connect", &endpoint, "--slots", "1"], &env);
    launch(&s, "b", "login", &src, &endpoint, &["--credentials", &client_cred]);
    wait_for("the first result", Duration::from_secs(60), || s.status_counts("login").done >= 1);
    s.worker_env("d", "wd", &["--connect", &endpoint, "--slots", "1"], &env);
    s.wait_finished("login", Duration::from_secs(120));
    assert_exactly_once_and_identical(&s, "login", &reference);
    let holders: std::collections::BTreeSet<String> = s.attempts().into_iter().map(|a| a.worker_id).collect();
    assert!(holders.contains("wd"), "the worker attached mid-sweep got no job: {holders:?}");
    let status = s.client("d", "status", &["--connect", &endpoint, "--credentials", &client_cred]);
    assert!(status.status.success(), "{}", String::from_utf8_lossy(&status.stderr));
    assert!(String::from_utf8_lossy(&status.stdout).contains("wd"));
}

/// A CA and a router certificate for `ip` (an IP subjectAltName), made for this test.
fn tls_files(s: &Site, ip: &str) -> (String, String, String) {
    use rcgen::{BasicConstraints, CertificateParams, CertifiedIssuer, IsCa, KeyPair, SanType};
    let mut ca_params = CertificateParams::new(Vec::<String>::new()).unwrap();
    ca_params.is_ca = IsCa::Ca(BasicConstraints::Unconstrained);
    let ca = CertifiedIssuer::self_signed(ca_params, KeyPair::generate().unwrap()).unwrap();
    let key = KeyPair::generate().unwrap();
    let mut params = CertificateParams::new(Vec::<String>::new()).unwrap();
    params.subject_alt_names = vec![SanType::IpAddress(ip.parse().unwrap())];
    let cert = params.signed_by(&key, &ca).unwrap();
    let paths =
        (s.write("ca.pem", &ca.pem()), s.write("router.pem", &cert.pem()), s.write("router.key", &key.serialize_pem()));
    (paths.0.display().to_string(), paths.1.display().to_string(), paths.2.display().to_string())
}

#[test]
fn tls_and_credentials_on_every_link_keep_strangers_out() {
    let src = tiny_sweep("secure", 3);
    let reference = loopback_reference("secure", &src);
    // d: a worker with a wrong password; e: the right one but no CA.
    let mut s = Site::new("tls", &["c", "r", "a", "b", "d", "e"]);
    let r = s.host("r").addr;
    let endpoint = format!("tls/{r}:7447");
    let (ca, cert, key) = tls_files(&s, &r);
    let users = s.write("users.txt", "worker:w-secret\nclient:c-secret\ncoord:k-secret\n");
    let coord_cred = s.write("coord.cred", "coord:k-secret\n");
    let worker_cred = s.write("worker.cred", "worker:w-secret\n");
    let bad_cred = s.write("bad.cred", "worker:not-the-password\n");
    let client_cred = s.write("client.cred", "client:c-secret\n");
    let p = |p: &std::path::Path| p.display().to_string();
    let config = print_zenoh_config(
        &s,
        &[
            "--users",
            &p(&users),
            "--coordinator-user",
            "coord",
            "--listen",
            &endpoint,
            "--tls-cert",
            &cert,
            "--tls-key",
            &key,
        ],
    );
    let text = fs::read_to_string(&config).unwrap();
    assert!(text.contains("access_control") && text.contains("listen_certificate"), "{text}");
    start_zenohd(&mut s, "r", &config);
    s.coordinator(
        "c",
        &["--connect", &endpoint, "--tls-ca", &ca, "--credentials", &p(&coord_cred), "--lease-secs", "10"],
    );
    wait_for("the coordinator's database", Duration::from_secs(30), || s.db.exists());
    let worker = |cred: &std::path::Path, ca: Option<&str>| {
        let mut v = vec![
            "--connect".to_owned(),
            endpoint.clone(),
            "--credentials".into(),
            p(cred),
            "--slots".into(),
            "1".into(),
        ];
        if let Some(ca) = ca {
            v.extend(["--tls-ca".to_owned(), ca.to_owned()]);
        }
        v
    };
    for (host, id, v) in
        [("d", "wrong-password", worker(&bad_cred, Some(&ca))), ("e", "no-ca", worker(&worker_cred, None))]
    {
        s.worker(host, id, &v.iter().map(String::as_str).collect::<Vec<_>>());
    }
    // Unauthenticated or untrusting clients are refused; plain TCP gets nowhere.
    let sweep = s.write("secure.toml", &src);
    let sw = sweep.to_str().unwrap();
    let refused = s.client("a", "launch", &[sw, "--connect", &endpoint, "--tls-ca", &ca, "--timeout", "3"]);
    assert!(!refused.status.success(), "a client without credentials submitted");
    let refused =
        s.client("a", "launch", &[sw, "--connect", &endpoint, "--credentials", &p(&client_cred), "--timeout", "3"]);
    assert!(!refused.status.success(), "a client without the CA submitted");
    let plain = s.client("a", "launch", &[sw, "--connect", &format!("tcp/{r}:7447"), "--timeout", "3"]);
    assert!(!plain.status.success(), "plain TCP reached the TLS router");
    // A worker's credentials do not allow submitting (the ACL drops the query).
    let as_worker = s.client(
        "a",
        "launch",
        &[sw, "--connect", &endpoint, "--tls-ca", &ca, "--credentials", &p(&worker_cred), "--timeout", "3"],
    );
    assert!(!as_worker.status.success(), "the worker user submitted a sweep");
    assert!(
        String::from_utf8_lossy(&as_worker.stderr).contains("no coordinator answered"),
        "{}",
        String::from_utf8_lossy(&as_worker.stderr)
    );
    assert_eq!(s.status_counts("secure").total(), 0);
    for (host, id) in [("a", "wa"), ("b", "wb")] {
        let v = worker(&worker_cred, Some(&ca));
        s.worker(host, id, &v.iter().map(String::as_str).collect::<Vec<_>>());
    }
    launch(&s, "a", "secure", &src, &endpoint, &["--tls-ca", &ca, "--credentials", &p(&client_cred), "--wait"]);
    assert_exactly_once_and_identical(&s, "secure", &reference);
    let holders: std::collections::BTreeSet<String> = s.attempts().into_iter().map(|a| a.worker_id).collect();
    assert_eq!(holders, ["wa", "wb"].map(String::from).into(), "only the authorised workers ran jobs");
    for id in ["wrong-password", "no-ca"] {
        let log = s.procs[id].log_text();
        assert!(log.contains("not connected yet"), "{id}: {log}");
        assert!(!log.contains("worker ready"), "{id}: {log}");
    }
    let status = s.client("b", "status", &["--connect", &endpoint, "--tls-ca", &ca, "--credentials", &p(&client_cred)]);
    assert!(status.status.success(), "{}", String::from_utf8_lossy(&status.stderr));
    let text = String::from_utf8_lossy(&status.stdout);
    assert!(!text.contains("wrong-password") && !text.contains("no-ca"), "{text}");
}

#[test]
fn a_partitioned_worker_host_rejoins_and_its_late_delivery_counts_once() {
    let src = tiny_sweep("partition", 4);
    let reference = loopback_reference("partition", &src);
    let (mut s, endpoint) = routed_site("part", &["--lease-secs", "3", "--grace-secs", "2"]);
    s.worker("a", "wa", &["--connect", &endpoint, "--slots", "1"]);
    launch(&s, "b", "partition", &src, &endpoint, &[]);
    wait_for("wa to hold a job", Duration::from_secs(60), || !s.open_attempts_of("wa").is_empty());
    let held = s.open_attempts_of("wa")[0].clone();
    // Mid-job, a's link goes down for longer than the coordinator's lease and Zenoh's link
    // lease (10 s): the coordinator re-queues the job, b does it.
    s.net.partition("a");
    let cut_at = Instant::now();
    s.worker("b", "wb", &["--connect", &endpoint, "--slots", "1"]);
    wait_for("the partitioned attempt to end", Duration::from_secs(30), || {
        s.attempts().iter().any(|a| a.job_id == held.job_id && a.attempt == held.attempt && a.outcome.is_some())
    });
    let ended = s.attempts().into_iter().find(|a| a.job_id == held.job_id && a.attempt == held.attempt).unwrap();
    assert!(matches!(ended.outcome, Some(AttemptOutcome::Expired | AttemptOutcome::Lost)), "{ended:?}");
    // Meanwhile a finished its job: the outcome waits in its spool.
    wait_for("a's outcome in its spool", Duration::from_secs(30), || s.spooled() >= 1);
    std::thread::sleep(Duration::from_secs(12).saturating_sub(cut_at.elapsed()));
    s.net.heal("a");
    s.wait_finished("partition", Duration::from_secs(120));
    // a reconnects by itself and its late delivery is acknowledged (its spool drains), once.
    wait_for("a's late delivery to be acknowledged", Duration::from_secs(60), || s.spooled() == 0);
    assert_exactly_once_and_identical(&s, "partition", &reference);
    let attempts = s.attempts();
    let of_job: Vec<_> = attempts.iter().filter(|a| a.job_id == held.job_id).collect();
    assert!(of_job.len() >= 2, "{of_job:#?}");
    // Its result came too late (b's was kept: a's delivery was stale) or just in time (a's
    // was kept and b's attempt superseded); either way one result.
    let log = s.procs["wa"].log_text();
    let kept_a = attempts
        .iter()
        .any(|a| a.job_id == held.job_id && a.attempt == held.attempt && a.outcome == Some(AttemptOutcome::Done));
    assert!(kept_a || log.contains("delivery not needed any more"), "{of_job:#?}\n{log}");
    assert!(s.procs.get_mut("wa").unwrap().exited().is_none(), "wa died: {log}");
    eprintln!("attempts of the partitioned job: {of_job:?}");
}

#[test]
fn a_router_killed_mid_sweep_and_restarted_is_rejoined_by_everyone() {
    let src = tiny_sweep("crash", 5);
    let reference = loopback_reference("crash", &src);
    let (mut s, endpoint) = routed_site("crash", &["--lease-secs", "10", "--grace-secs", "5"]);
    s.worker("a", "wa", &["--connect", &endpoint, "--slots", "1"]);
    s.worker("b", "wb", &["--connect", &endpoint, "--slots", "1"]);
    launch(&s, "a", "crash", &src, &endpoint, &[]);
    wait_for("jobs done and running", Duration::from_secs(60), || {
        let c = s.status_counts("crash");
        c.done >= 2 && c.running >= 1
    });
    let before = s.status_counts("crash");
    s.proc("zenohd").kill9();
    std::thread::sleep(Duration::from_secs(2));
    let config = s.path("zenohd.json5");
    start_zenohd(&mut s, "r", &config);
    s.wait_finished("crash", Duration::from_secs(120));
    assert!(before.done < 10, "the sweep was over before the crash: {before:?}");
    assert_exactly_once_and_identical(&s, "crash", &reference);
    // Nobody was restarted: the same coordinator and worker processes finished the sweep.
    for name in ["coordinator", "wa", "wb"] {
        let p = s.proc(name);
        assert!(p.exited().is_none(), "{name} exited: {}", p.log_text());
    }
    let status = s.client("b", "status", &["--connect", &endpoint]);
    assert!(status.status.success(), "{}", String::from_utf8_lossy(&status.stderr));
}

#[test]
fn a_slow_lossy_stalling_link_through_the_fault_proxy() {
    let src = tiny_sweep("faulty", 5);
    let reference = loopback_reference("faulty", &src);
    let (mut s, endpoint) = routed_site("proxy", &["--lease-secs", "3", "--grace-secs", "2"]);
    let r = s.host("r").addr;
    let proxy = Proxy::start(&s.host("a").ns, &format!("{r}:7447"));
    proxy.set_delay(Duration::from_millis(40));
    proxy.set_loss(0.05);
    let via = format!("tcp/127.0.0.1:{}", proxy.port);
    s.worker("a", "wa", &["--connect", &via, "--slots", "2"]);
    s.worker("b", "wb", &["--connect", &endpoint, "--slots", "1"]);
    launch(&s, "b", "faulty", &src, &endpoint, &[]);
    wait_for("wa to hold a job", Duration::from_secs(60), || !s.open_attempts_of("wa").is_empty());
    // A stall longer than the lease: wa's attempts expire, their late results are stale.
    proxy.stall(true);
    std::thread::sleep(Duration::from_secs(5));
    proxy.stall(false);
    wait_for("wa to hold a job again", Duration::from_secs(60), || {
        !s.open_attempts_of("wa").is_empty() || s.status_counts("faulty").finished()
    });
    // The connection cut, and every new connection dropped for 3 s: the worker keeps trying
    // and reconnects through the proxy once connections get through again.
    proxy.set_drop(1.0);
    proxy.cut();
    std::thread::sleep(Duration::from_secs(3));
    proxy.set_drop(0.0);
    wait_for("wa to reconnect through the proxy", Duration::from_secs(30), || proxy.stats().connections >= 2);
    s.wait_finished("faulty", Duration::from_secs(120));
    wait_for("the spools to drain", Duration::from_secs(60), || s.spooled() == 0);
    assert_exactly_once_and_identical(&s, "faulty", &reference);
    let stats = proxy.stats();
    assert!(stats.connections >= 2, "the worker did not reconnect through the proxy: {stats:?}");
    assert!(stats.lost_chunks > 0 && stats.bytes > 0 && stats.dropped > 0, "{stats:?}");
    assert!(s.procs.get_mut("wa").unwrap().exited().is_none());
    eprintln!("fault proxy: {stats:?}");
}
