//! A user-space TCP fault proxy (this kernel has no `netem`): it listens inside one host's
//! network namespace and forwards every connection to an upstream address, with
//!
//! - **delay**: each chunk is forwarded this long after it arrived (latency, not a rate limit);
//! - **loss**: this fraction of the chunks is lost and, as TCP would, resent after a
//!   retransmission timeout of 200 ms; later chunks wait behind it (head-of-line blocking).
//!   The losses are evenly spread and deterministic, the first chunk of each direction of each
//!   connection among them: a test that sets a loss sees losses however little it sends;
//! - **stall**: nothing is forwarded in either direction while stalled (a black hole that keeps
//!   the connections open), then everything buffered flows again;
//! - **drop**: each new connection is dropped (accepted and closed at once, nothing forwarded)
//!   with this probability, as a flaky middlebox would;
//! - **cut**: every open connection is closed at once (both sides see the link drop); new
//!   connections are accepted (unless dropped).
//!
//! The proxy runs on a thread of its own that has entered the namespace, with a
//! single-threaded Tokio runtime, so all its sockets live there.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, Ordering};
use std::time::{Duration, Instant};

use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream};
use tokio::sync::{mpsc, oneshot, watch};

const RTO: Duration = Duration::from_millis(200);

#[derive(Default)]
struct Faults {
    delay_ms: AtomicU64,
    /// Loss probability in parts per million.
    loss_ppm: AtomicU32,
    stalled: AtomicBool,
    /// Probability that a new connection is dropped, in parts per million.
    drop_ppm: AtomicU32,
    dropped: AtomicU64,
    connections: AtomicU64,
    lost_chunks: AtomicU64,
    bytes: AtomicU64,
}

/// Connections forwarded and dropped, chunks lost (and resent), bytes forwarded.
#[derive(Debug, Clone, Copy)]
pub struct ProxyStats {
    pub connections: u64,
    pub dropped: u64,
    pub lost_chunks: u64,
    pub bytes: u64,
}

pub struct Proxy {
    /// The port it listens on, on 127.0.0.1 of its host.
    pub port: u16,
    faults: Arc<Faults>,
    cut: watch::Sender<u64>,
    stop: Option<oneshot::Sender<()>>,
    thread: Option<std::thread::JoinHandle<()>>,
}

impl Proxy {
    /// Starts a proxy in namespace `ns`, listening on 127.0.0.1 (a free port), forwarding to
    /// `upstream` (`ADDR:PORT`).
    pub fn start(ns: &str, upstream: &str) -> Proxy {
        let faults = Arc::new(Faults::default());
        let (cut, cut_rx) = watch::channel(0u64);
        let (stop, stop_rx) = oneshot::channel();
        let (port_tx, port_rx) = std::sync::mpsc::channel();
        let (ns, upstream, f) = (ns.to_owned(), upstream.to_owned(), faults.clone());
        let thread = std::thread::spawn(move || {
            crate::setns::enter(&ns).unwrap_or_else(|e| panic!("the proxy cannot enter namespace {ns}: {e}"));
            let rt = tokio::runtime::Builder::new_current_thread().enable_all().build().unwrap();
            rt.block_on(async move {
                let listener = TcpListener::bind("127.0.0.1:0").await.unwrap();
                port_tx.send(listener.local_addr().unwrap().port()).unwrap();
                let accept = async {
                    let mut rng = Rng::new();
                    loop {
                        let Ok((client, _)) = listener.accept().await else { continue };
                        if rng.below_ppm(f.drop_ppm.load(Ordering::SeqCst)) {
                            f.dropped.fetch_add(1, Ordering::SeqCst);
                            drop(client);
                            continue;
                        }
                        let (upstream, f, cut_rx) = (upstream.clone(), f.clone(), cut_rx.clone());
                        tokio::spawn(async move {
                            if let Ok(server) = TcpStream::connect(&upstream).await {
                                f.connections.fetch_add(1, Ordering::SeqCst);
                                forward(client, server, f, cut_rx).await;
                            }
                        });
                    }
                };
                tokio::select! {
                    () = accept => {}
                    _ = stop_rx => {}
                }
            });
        });
        let port = port_rx.recv_timeout(Duration::from_secs(10)).expect("the proxy did not start");
        Proxy { port, faults, cut, stop: Some(stop), thread: Some(thread) }
    }

    pub fn set_delay(&self, delay: Duration) {
        self.faults.delay_ms.store(delay.as_millis() as u64, Ordering::SeqCst);
    }

    /// Loss probability of a chunk, 0..=1.
    pub fn set_loss(&self, p: f64) {
        self.faults.loss_ppm.store((p.clamp(0.0, 1.0) * 1e6) as u32, Ordering::SeqCst);
    }

    /// Probability that a new connection is dropped, 0..=1.
    pub fn set_drop(&self, p: f64) {
        self.faults.drop_ppm.store((p.clamp(0.0, 1.0) * 1e6) as u32, Ordering::SeqCst);
    }

    pub fn stall(&self, on: bool) {
        self.faults.stalled.store(on, Ordering::SeqCst);
    }

    /// Closes every open connection.
    pub fn cut(&self) {
        self.cut.send_modify(|g| *g += 1);
    }

    /// What the proxy did so far.
    pub fn stats(&self) -> ProxyStats {
        let f = &self.faults;
        ProxyStats {
            connections: f.connections.load(Ordering::SeqCst),
            dropped: f.dropped.load(Ordering::SeqCst),
            lost_chunks: f.lost_chunks.load(Ordering::SeqCst),
            bytes: f.bytes.load(Ordering::SeqCst),
        }
    }
}

impl Drop for Proxy {
    fn drop(&mut self) {
        if let Some(stop) = self.stop.take() {
            let _ = stop.send(());
        }
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

async fn forward(client: TcpStream, server: TcpStream, f: Arc<Faults>, mut cut: watch::Receiver<u64>) {
    cut.borrow_and_update();
    let _ = client.set_nodelay(true);
    let _ = server.set_nodelay(true);
    let (cr, cw) = client.into_split();
    let (sr, sw) = server.into_split();
    let pipes = async {
        tokio::join!(pipe(cr, sw, f.clone()), pipe(sr, cw, f.clone()));
    };
    tokio::select! {
        () = pipes => {}
        _ = cut.changed() => {}
    }
}

/// One direction: a reader that stamps chunks, a writer that releases them when due.
async fn pipe(mut from: tokio::net::tcp::OwnedReadHalf, mut to: tokio::net::tcp::OwnedWriteHalf, f: Arc<Faults>) {
    let (tx, mut rx) = mpsc::unbounded_channel::<(Instant, Vec<u8>)>();
    let read = async move {
        let mut buf = vec![0u8; 64 * 1024];
        loop {
            match from.read(&mut buf).await {
                Ok(0) | Err(_) => break,
                Ok(n) => {
                    if tx.send((Instant::now(), buf[..n].to_vec())).is_err() {
                        break;
                    }
                }
            }
        }
    };
    let write = async move {
        let mut losses = Losses::default();
        while let Some((arrived, chunk)) = rx.recv().await {
            let mut due = arrived + Duration::from_millis(f.delay_ms.load(Ordering::SeqCst));
            if losses.next_lost(f.loss_ppm.load(Ordering::SeqCst)) {
                f.lost_chunks.fetch_add(1, Ordering::SeqCst);
                due += RTO;
            }
            tokio::time::sleep_until(due.into()).await;
            while f.stalled.load(Ordering::SeqCst) {
                tokio::time::sleep(Duration::from_millis(10)).await;
            }
            if to.write_all(&chunk).await.is_err() {
                break;
            }
            f.bytes.fetch_add(chunk.len() as u64, Ordering::SeqCst);
        }
        let _ = to.shutdown().await;
    };
    tokio::join!(read, write);
}

/// Which chunks are lost: error diffusion over the loss rate, so that a rate p loses one chunk
/// in every 1/p, starting with the first.
#[derive(Default)]
struct Losses {
    /// Loss owed, in parts per million; a chunk is lost when it reaches one whole chunk.
    owed_ppm: u64,
    started: bool,
}

impl Losses {
    fn next_lost(&mut self, ppm: u32) -> bool {
        if ppm == 0 {
            return false;
        }
        if !self.started {
            self.started = true;
            self.owed_ppm = 1_000_000;
        } else {
            self.owed_ppm += u64::from(ppm);
        }
        let lost = self.owed_ppm >= 1_000_000;
        if lost {
            self.owed_ppm -= 1_000_000;
        }
        lost
    }
}

/// xorshift64*: enough randomness for fault injection, no dependency.
struct Rng(u64);

impl Rng {
    fn new() -> Rng {
        let t = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap_or_default();
        Rng(t.as_nanos() as u64 | 1)
    }

    fn below_ppm(&mut self, ppm: u32) -> bool {
        if ppm == 0 {
            return false;
        }
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        (self.0.wrapping_mul(0x2545_f491_4f6c_dd1d) % 1_000_000) < u64::from(ppm)
    }
}
