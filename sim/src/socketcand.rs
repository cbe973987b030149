//! A socketcand-compatible TCP server (raw mode), so other processes and standard tools
//! (python-can `interface="socketcand"`, python `canopen`, the host's socketcand backend) join a bus.
//!
//! Wire protocol (linux-can/socketcand `state_raw.c`, as python-can speaks it):
//! server greets `< hi >`; `< open CHANNEL >` → `< ok >`; `< rawmode >` → `< ok >`; `< echo >` →
//! `< echo >`; then the client sends `< send ID DLC B0 B1 … >` (hex; bytes unpadded or padded) and
//! receives `< frame ID SEC.USEC DATA >` with `ID` = `%03X`/`%08X` and `DATA` contiguous `%02X`
//! (empty data → two spaces before `>`). Unknown commands get `< error unknown command >`.
//! Every reply is its own write, and a client only receives frames 10 ms after its rawmode `< ok >`
//! (python-can reads the `< ok >` with one `recv` and compares it exactly). A client's own frames
//! are never sent back to it.
//!
//! Two ways to run it:
//! * [`SocketcandServer::run_hub`]: no simulation, a pure relay between clients (for tests).
//! * [`serve_realtime`]: the simulated world advances with the wall clock; frames from TCP clients
//!   enter the bus through a [`SimBusClient`] node (and are relayed to the other TCP clients at
//!   once), every frame on the simulated bus goes to every TCP client, time-stamped with virtual
//!   time (seconds since the start of the simulation).
//!
//! Threads: one acceptor, one reader per client; writes happen from the caller's thread.

use std::io::{self, Read, Write};
use std::net::{Shutdown, SocketAddr, TcpListener, TcpStream, ToSocketAddrs};
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, Sender};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration as StdDuration, Instant as StdInstant, SystemTime, UNIX_EPOCH};

use embedded_can::{ExtendedId, Frame, Id, StandardId};
use protocol::time::{Duration, Instant};
use protocol::wire::CanFrame;

use crate::world::SimBusClient;

/// Delay between the rawmode `< ok >` and the first frame pushed to a client.
const HANDSHAKE_GRACE: StdDuration = StdDuration::from_millis(10);
/// Longest command accepted before the connection is dropped (bytes).
const MAX_COMMAND: usize = 512;

/// A frame sent by one TCP client.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Incoming {
    /// Connection number (unique per server).
    pub client: u64,
    /// The frame.
    pub frame: CanFrame,
}

struct Conn {
    id: u64,
    stream: TcpStream,
}

struct Shared {
    channel: String,
    clients: Mutex<Vec<Conn>>,
    stop: AtomicBool,
    next_id: AtomicU64,
}

impl Shared {
    fn clients(&self) -> MutexGuard<'_, Vec<Conn>> {
        // A reader thread that panicked cannot leave the list inconsistent (push/retain only).
        self.clients.lock().unwrap_or_else(|p| p.into_inner())
    }
}

/// The server. Dropping it stops accepting and disconnects every client.
pub struct SocketcandServer {
    addr: SocketAddr,
    shared: Arc<Shared>,
    rx: Receiver<Incoming>,
    acceptor: Option<JoinHandle<()>>,
}

impl SocketcandServer {
    /// Listens on `addr` (e.g. `127.0.0.1:0` for a free port) serving bus `channel` (e.g. `can0`).
    pub fn bind(addr: impl ToSocketAddrs, channel: &str) -> io::Result<Self> {
        let listener = TcpListener::bind(addr)?;
        let local = listener.local_addr()?;
        let shared = Arc::new(Shared {
            channel: channel.to_string(),
            clients: Mutex::new(Vec::new()),
            stop: AtomicBool::new(false),
            next_id: AtomicU64::new(1),
        });
        let (tx, rx) = mpsc::channel();
        let sh = shared.clone();
        let acceptor = std::thread::Builder::new()
            .name("socketcand-accept".into())
            .spawn(move || accept_loop(listener, sh, tx))?;
        Ok(SocketcandServer {
            addr: local,
            shared,
            rx,
            acceptor: Some(acceptor),
        })
    }

    /// The bound address (the real port when bound to port 0).
    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    /// Clients in raw mode receiving frames.
    pub fn client_count(&self) -> usize {
        self.shared.clients().len()
    }

    /// Next frame from a client, waiting at most `timeout`.
    pub fn recv_timeout(&self, timeout: StdDuration) -> Option<Incoming> {
        self.rx.recv_timeout(timeout).ok()
    }

    /// A frame from a client if one is waiting.
    pub fn try_recv(&self) -> Option<Incoming> {
        self.rx.try_recv().ok()
    }

    /// Sends `frame` to every raw-mode client except `except`, time-stamped `ts` (since the
    /// Unix epoch for a hub, since simulation start for a simulated bus). Clients whose socket
    /// fails are dropped.
    pub fn broadcast(&self, frame: &CanFrame, ts: StdDuration, except: Option<u64>) {
        let line = format_frame(frame, ts);
        let mut clients = self.shared.clients();
        clients.retain_mut(|c| {
            if Some(c.id) == except {
                return true;
            }
            match c.stream.write_all(line.as_bytes()) {
                Ok(()) => true,
                Err(e) => {
                    log::info!("socketcand: dropping client {}: {e}", c.id);
                    let _ = c.stream.shutdown(Shutdown::Both);
                    false
                }
            }
        });
    }

    /// Hub mode: relays every client's frames to all other clients (wall-clock timestamps)
    /// until `stop` is set.
    pub fn run_hub(&self, stop: &AtomicBool) {
        while !stop.load(Ordering::Relaxed) {
            if let Some(inc) = self.recv_timeout(StdDuration::from_millis(20)) {
                let ts = SystemTime::now()
                    .duration_since(UNIX_EPOCH)
                    .unwrap_or_default();
                self.broadcast(&inc.frame, ts, Some(inc.client));
            }
        }
    }

    /// Hub mode on a background thread; returns a handle that stops it.
    pub fn spawn_hub(addr: impl ToSocketAddrs, channel: &str) -> io::Result<HubHandle> {
        let server = SocketcandServer::bind(addr, channel)?;
        let addr = server.local_addr();
        let stop = Arc::new(AtomicBool::new(false));
        let st = stop.clone();
        let thread = std::thread::Builder::new()
            .name("socketcand-hub".into())
            .spawn(move || server.run_hub(&st))?;
        Ok(HubHandle {
            addr,
            stop,
            thread: Some(thread),
        })
    }
}

impl Drop for SocketcandServer {
    fn drop(&mut self) {
        self.shared.stop.store(true, Ordering::Relaxed);
        // Unblock accept().
        let _ = TcpStream::connect(self.addr);
        if let Some(t) = self.acceptor.take() {
            let _ = t.join();
        }
        for c in self.shared.clients().drain(..) {
            let _ = c.stream.shutdown(Shutdown::Both);
        }
    }
}

/// A hub running on its own thread ([`SocketcandServer::spawn_hub`]); dropping it stops the hub.
pub struct HubHandle {
    addr: SocketAddr,
    stop: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl HubHandle {
    /// Where clients connect.
    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }
}

impl Drop for HubHandle {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

fn accept_loop(listener: TcpListener, shared: Arc<Shared>, tx: Sender<Incoming>) {
    for conn in listener.incoming() {
        if shared.stop.load(Ordering::Relaxed) {
            break;
        }
        let Ok(stream) = conn else { continue };
        let _ = stream.set_nodelay(true);
        let sh = shared.clone();
        let tx = tx.clone();
        let id = shared.next_id.fetch_add(1, Ordering::Relaxed);
        let spawned = std::thread::Builder::new()
            .name(format!("socketcand-client-{id}"))
            .spawn(move || {
                if let Err(e) = serve_client(stream, id, &sh, &tx) {
                    log::info!("socketcand: client {id} closed: {e}");
                }
                sh.clients().retain(|c| c.id != id);
            });
        if let Err(e) = spawned {
            log::warn!("socketcand: cannot spawn client thread: {e}");
        }
    }
}

fn reply(stream: &mut TcpStream, text: &str) -> io::Result<()> {
    stream.write_all(text.as_bytes())?;
    stream.flush()
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum State {
    Greeted,
    Opened,
    Raw,
}

fn serve_client(
    mut stream: TcpStream,
    id: u64,
    shared: &Shared,
    tx: &Sender<Incoming>,
) -> io::Result<()> {
    reply(&mut stream, "< hi >")?;
    let mut state = State::Greeted;
    let mut buf: Vec<u8> = Vec::with_capacity(1024);
    let mut chunk = [0u8; 1024];
    loop {
        let n = stream.read(&mut chunk)?;
        if n == 0 || shared.stop.load(Ordering::Relaxed) {
            return Ok(());
        }
        buf.extend_from_slice(&chunk[..n]);
        while let Some(start) = buf.iter().position(|&c| c == b'<') {
            let Some(len) = buf[start..].iter().position(|&c| c == b'>') else {
                if buf.len() - start > MAX_COMMAND {
                    return Err(io::Error::new(
                        io::ErrorKind::InvalidData,
                        "command longer than 512 bytes without '>'",
                    ));
                }
                buf.drain(..start);
                break;
            };
            let cmd = String::from_utf8_lossy(&buf[start + 1..start + len]).into_owned();
            buf.drain(..start + len + 1);
            let words: Vec<&str> = cmd.split_whitespace().collect();
            match (state, words.as_slice()) {
                (_, ["echo"]) => reply(&mut stream, "< echo >")?,
                (State::Greeted, ["open", bus]) => {
                    if *bus == shared.channel {
                        state = State::Opened;
                        reply(&mut stream, "< ok >")?;
                    } else {
                        reply(&mut stream, "< error could not open bus >")?;
                    }
                }
                (State::Opened, ["rawmode"]) => {
                    state = State::Raw;
                    reply(&mut stream, "< ok >")?;
                    std::thread::sleep(HANDSHAKE_GRACE);
                    let w = stream.try_clone()?;
                    shared.clients().push(Conn { id, stream: w });
                }
                (State::Raw, ["send", rest @ ..]) => match parse_send(rest) {
                    Ok(frame) => {
                        if tx.send(Incoming { client: id, frame }).is_err() {
                            return Ok(());
                        }
                    }
                    Err(e) => reply(&mut stream, &format!("< error {e} >"))?,
                },
                _ => reply(&mut stream, "< error unknown command >")?,
            }
        }
    }
}

/// Parses the words after `send`: `ID DLC B0 …` (all hex).
pub fn parse_send(words: &[&str]) -> Result<CanFrame, String> {
    let [id_txt, dlc_txt, bytes @ ..] = words else {
        return Err("send needs ID DLC [bytes]".into());
    };
    let raw = u32::from_str_radix(id_txt, 16).map_err(|_| format!("bad identifier '{id_txt}'"))?;
    let id: Id = if id_txt.len() <= 3 {
        StandardId::new(raw as u16)
            .filter(|_| raw <= 0x7FF)
            .map(Id::Standard)
            .ok_or_else(|| format!("standard identifier '{id_txt}' > 7FF"))?
    } else {
        ExtendedId::new(raw)
            .map(Id::Extended)
            .ok_or_else(|| format!("extended identifier '{id_txt}' > 1FFFFFFF"))?
    };
    let dlc = usize::from_str_radix(dlc_txt, 16)
        .ok()
        .filter(|d| *d <= 8)
        .ok_or_else(|| format!("bad DLC '{dlc_txt}' (0..=8)"))?;
    if bytes.len() != dlc {
        return Err(format!("DLC {dlc} but {} data bytes", bytes.len()));
    }
    let mut data = [0u8; 8];
    for (i, b) in bytes.iter().enumerate() {
        data[i] = u8::from_str_radix(b, 16).map_err(|_| format!("bad data byte {i}: '{b}'"))?;
    }
    CanFrame::new(id, &data[..dlc]).ok_or_else(|| "bad frame".to_string())
}

/// `< frame ID SEC.USEC DATA >` for `frame` at `ts`.
pub fn format_frame(frame: &CanFrame, ts: StdDuration) -> String {
    use std::fmt::Write as _;
    let mut s = String::with_capacity(48);
    let id = if frame.is_extended() {
        format!("{:08X}", frame.raw_id())
    } else {
        format!("{:03X}", frame.raw_id())
    };
    let _ = write!(
        s,
        "< frame {id} {}.{:06} ",
        ts.as_secs(),
        ts.subsec_micros()
    );
    for b in frame.payload() {
        let _ = write!(s, "{b:02X}");
    }
    s.push_str(" >");
    s
}

/// How long [`serve_realtime`] runs.
#[derive(Clone, Debug, Default)]
pub struct RealtimeOptions {
    /// Stop after this much virtual (= wall) time; `None` = until `stop`.
    pub duration: Option<Duration>,
    /// Set from another thread to stop.
    pub stop: Option<Arc<AtomicBool>>,
}

/// What a real-time run did.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct RealtimeStats {
    /// Frames from TCP clients put on the simulated bus.
    pub frames_in: u64,
    /// Frames from the simulated bus sent to the TCP clients.
    pub frames_out: u64,
    /// Largest lag of virtual behind wall time observed at a pacing point, µs.
    pub max_lag_us: u64,
}

/// Runs the world behind `client` paced by the wall clock, bridging `server`'s TCP clients onto
/// the simulated bus. Returns when the duration elapsed or `stop` was set.
pub fn serve_realtime(
    client: &mut SimBusClient,
    server: &SocketcandServer,
    opts: &RealtimeOptions,
) -> RealtimeStats {
    let mut stats = RealtimeStats::default();
    let wall0 = StdInstant::now();
    let v0 = client.now();
    let end = opts.duration.map(|d| v0 + d);
    let mut pending: Option<Incoming> = None;
    loop {
        if opts
            .stop
            .as_ref()
            .is_some_and(|s| s.load(Ordering::Relaxed))
        {
            break;
        }
        let elapsed = wall0.elapsed();
        let mut target = v0 + elapsed;
        if let Some(e) = end {
            target = target.min(e);
        }
        let lag = target.as_micros().saturating_sub(client.now().as_micros());
        stats.max_lag_us = stats.max_lag_us.max(lag);
        // Frames from TCP clients: relay to the other clients, inject into the bus.
        while let Some(inc) = pending.take().or_else(|| server.try_recv()) {
            let ts = to_std(client.now() - Instant::ZERO);
            server.broadcast(&inc.frame, ts, Some(inc.client));
            match client.send(&inc.frame) {
                Ok(()) => stats.frames_in += 1,
                Err(e) => log::warn!("socketcand: frame from client {} dropped: {e}", inc.client),
            }
        }
        // Advance to the wall-clock target, forwarding every frame the host node receives.
        loop {
            match client.recv_timed(target) {
                Ok(Some((t, f))) => {
                    server.broadcast(&f, to_std(t - Instant::ZERO), None);
                    stats.frames_out += 1;
                }
                Ok(None) => break,
                Err(e) => log::warn!("socketcand: simulated bus: {e}"),
            }
        }
        if end.is_some_and(|e| client.now() >= e) {
            break;
        }
        // Sleep until the next simulated event is due or a client sends something.
        let next = client.world_mut().next_event_time();
        let wait_us = next.map_or(1000, |t| t.as_micros().saturating_sub(target.as_micros()));
        let wait = StdDuration::from_micros(wait_us.clamp(50, 1000));
        pending = server.recv_timeout(wait);
    }
    stats
}

fn to_std(d: Duration) -> StdDuration {
    d
}
