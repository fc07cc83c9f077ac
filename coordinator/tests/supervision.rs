//! The coordinator supervises its database writer: when the writer dies (a panic), the
//! coordinator says so, instead of answering "unavailable" for ever.

use std::time::Duration;

use dha_coordinator::{Coordinator, CoordinatorConfig};
use dha_proto::net::{Mode, NetSettings};
use dha_proto::{Keys, WorkerHello};
use dha_test_support::free_port;

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_writer_panic_is_reported_not_swallowed() {
    let dir = tempfile::tempdir().unwrap();
    let mut net = NetSettings::new(Mode::Router);
    net.listen = vec![format!("tcp/127.0.0.1:{}", free_port())];
    let coordinator = Coordinator::start(CoordinatorConfig {
        db: dir.path().join("r.db"),
        keys: Keys::new("dha-test-supervision").unwrap(),
        net,
        zenoh_config: None,
        lease: Duration::from_secs(30),
        grace: Duration::from_secs(1),
        uploads: Default::default(),
    })
    .await
    .unwrap();
    // Healthy: no failure to report.
    assert!(tokio::time::timeout(Duration::from_millis(300), coordinator.failure()).await.is_err());
    coordinator.store().crash_writer().await;
    let why =
        tokio::time::timeout(Duration::from_secs(10), coordinator.failure()).await.expect("the failure is reported");
    assert!(why.contains("database writer panicked") && why.contains("crash injected"), "{why}");
    // And every further write is refused at once rather than hanging.
    let hello = WorkerHello { worker_id: "w1".into(), host: "host".into(), pid: 1, slots: 1, release: "test".into(), capabilities: dha_test_support::capabilities() };
    assert!(coordinator.store().hello(hello).await.is_err());
    coordinator.shutdown().await;
}
