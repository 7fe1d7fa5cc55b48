//! A fault-injecting TCP relay for the tests, loopback only: every byte it
//! forwards, in either direction, leaves a one-way `delay` plus a jitter
//! after it arrived (order kept, as TCP keeps it), and on demand it resets
//! every open connection (TCP RST), refuses new ones for a while, or stalls
//! all forwarding for a while.
//! The jitter comes from a seeded generator: the same seed, the same
//! delays per connection. Threads end with their connections; every wait
//! is bounded by the delays and stalls asked for.

use std::io::{Read, Write};
use std::net::{Shutdown, SocketAddr, TcpListener, TcpStream};
use std::os::fd::AsRawFd;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{mpsc, Arc, Mutex, Weak};
use std::time::{Duration, Instant};

/// What the relay does to the bytes it forwards.
#[derive(Clone, Copy, Default)]
pub struct Faults {
    /// One-way delay of every chunk.
    pub delay: Duration,
    /// Up to this much more, uniform, per chunk (never reordering).
    pub jitter: Duration,
    /// Seed of the jitter.
    pub seed: u64,
}

#[derive(Default)]
struct Shared {
    /// Both ends of every connection still forwarding (the `Weak` dies
    /// with its four pipe threads: a closed connection's sockets are let
    /// go at the next accept, not held until the test ends — a run of
    /// reconnects must not exhaust the process's descriptors).
    conns: Mutex<Vec<(TcpStream, TcpStream, Weak<()>)>>,
    /// No byte leaves before this instant (a stall).
    held_until: Mutex<Option<Instant>>,
    /// Connections made before this instant are closed at once (a link
    /// that stays down).
    refused_until: Mutex<Option<Instant>>,
    /// Connections accepted (the jitter stream of each is its own).
    accepted: AtomicU64,
}

pub struct Relay {
    pub port: u16,
    stop: Arc<AtomicBool>,
    shared: Arc<Shared>,
}

impl Drop for Relay {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
    }
}

/// SplitMix64: a small deterministic generator, enough for test jitter.
struct Jitter(u64);

impl Jitter {
    fn next(&mut self, max: Duration) -> Duration {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^= z >> 31;
        max.mul_f64((z >> 11) as f64 / (1u64 << 53) as f64)
    }
}

/// Forward `from` to `to`, each chunk late by the delay and jitter, never
/// before a stall ends.
fn pipe(
    mut from: TcpStream,
    mut to: TcpStream,
    faults: Faults,
    seed: u64,
    shared: Arc<Shared>,
    alive: Arc<()>,
) {
    let (tx, rx) = mpsc::channel::<(Instant, Vec<u8>)>();
    let alive_rx = alive.clone();
    std::thread::spawn(move || {
        let _alive = alive;
        let mut buf = vec![0u8; 64 * 1024];
        let mut jitter = Jitter(seed);
        let mut last = Instant::now();
        while let Ok(n) = from.read(&mut buf) {
            // A later chunk never overtakes an earlier one.
            let due = (Instant::now() + faults.delay + jitter.next(faults.jitter)).max(last);
            last = due;
            if n == 0 || tx.send((due, buf[..n].to_vec())).is_err() {
                break;
            }
        }
    });
    std::thread::spawn(move || {
        let _alive = alive_rx;
        while let Ok((due, bytes)) = rx.recv() {
            std::thread::sleep(due.saturating_duration_since(Instant::now()));
            // Stalls end (each is bounded); a new one may start meanwhile.
            loop {
                let held = *shared.held_until.lock().unwrap();
                match held {
                    Some(t) if t > Instant::now() => {
                        std::thread::sleep(t.saturating_duration_since(Instant::now()))
                    }
                    _ => break,
                }
            }
            if to.write_all(&bytes).is_err() {
                break;
            }
        }
        let _ = to.shutdown(Shutdown::Write);
    });
}

/// Close a socket with a TCP RST (SO_LINGER 0), not an orderly FIN.
fn reset(s: &TcpStream) {
    let linger = libc::linger {
        l_onoff: 1,
        l_linger: 0,
    };
    // SAFETY: a valid open socket and a correctly sized option value.
    unsafe {
        libc::setsockopt(
            s.as_raw_fd(),
            libc::SOL_SOCKET,
            libc::SO_LINGER,
            (&linger as *const libc::linger).cast(),
            std::mem::size_of::<libc::linger>() as libc::socklen_t,
        );
    }
    // Wakes the threads blocked on the socket; the last close sends the RST.
    let _ = s.shutdown(Shutdown::Both);
}

impl Relay {
    /// Reset every connection open now (both sides see it broken); those
    /// made later are untouched. Returns how many there were.
    pub fn reset_all(&self) -> usize {
        let conns = std::mem::take(&mut *self.shared.conns.lock().unwrap());
        for (a, b, _) in &conns {
            reset(a);
            reset(b);
        }
        conns.len()
    }

    /// Close every connection made in the next `d` at once (with
    /// [`Relay::reset_all`]: the links stay down that long).
    pub fn refuse_for(&self, d: Duration) {
        *self.shared.refused_until.lock().unwrap() = Some(Instant::now() + d);
    }

    /// Hold every byte from now on for `d` (a partition of all links).
    pub fn stall(&self, d: Duration) {
        *self.shared.held_until.lock().unwrap() = Some(Instant::now() + d);
    }
}

/// Listen on a free loopback port and relay every connection to `upstream`.
pub fn start(upstream: SocketAddr, faults: Faults) -> Relay {
    let listener = TcpListener::bind("127.0.0.1:0").unwrap();
    listener.set_nonblocking(true).unwrap();
    let port = listener.local_addr().unwrap().port();
    let stop = Arc::new(AtomicBool::new(false));
    let shared = Arc::new(Shared::default());
    let (flag, sh) = (stop.clone(), shared.clone());
    std::thread::spawn(move || {
        while !flag.load(Ordering::Relaxed) {
            match listener.accept() {
                Ok((client, _)) => {
                    let refused = *sh.refused_until.lock().unwrap();
                    if refused.is_some_and(|t| Instant::now() < t) {
                        reset(&client);
                        continue;
                    }
                    if client.set_nonblocking(false).is_err() {
                        continue;
                    }
                    let Ok(server) = TcpStream::connect(upstream) else {
                        continue;
                    };
                    let _ = (client.set_nodelay(true), server.set_nodelay(true));
                    // Out of descriptors: this connection fails, the relay goes on.
                    let clones = (|| {
                        Some((
                            client.try_clone().ok()?,
                            server.try_clone().ok()?,
                            client.try_clone().ok()?,
                            server.try_clone().ok()?,
                        ))
                    })();
                    let Some((c_kept, s_kept, c_pipe, s_pipe)) = clones else {
                        continue;
                    };
                    let n = sh.accepted.fetch_add(1, Ordering::Relaxed);
                    // Two jitter streams per connection, fixed by the seed.
                    let seed = faults.seed ^ (n << 1);
                    let alive = Arc::new(());
                    {
                        let mut conns = sh.conns.lock().unwrap();
                        conns.retain(|(_, _, a)| a.strong_count() > 0);
                        conns.push((c_kept, s_kept, Arc::downgrade(&alive)));
                    }
                    pipe(c_pipe, s_pipe, faults, seed, sh.clone(), alive.clone());
                    pipe(server, client, faults, seed | 1, sh.clone(), alive);
                }
                Err(_) => std::thread::sleep(Duration::from_millis(5)),
            }
        }
    });
    Relay { port, stop, shared }
}
