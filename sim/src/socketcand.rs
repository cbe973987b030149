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
//! are not sent back to it — unless it asked for them:
//!
//! **Own-frame echo (modrob's extension, opt-in).** socketcand's protocol has no echo (its
//! `< echo >` command is a keep-alive that answers `< echo >`). A client in raw mode that sends
//! `< ownframes >` gets `< ok >`, and from then on each of its own frames back as
//! `< sent ID SEC.USEC DATA >` (the `< frame … >` syntax with another keyword) when the frame is
//! on the bus: in [`serve_realtime`], when it entered the simulated bus; in hub mode, when it was
//! relayed. A real socketcand answers `< error unknown command >`, and the client goes on
//! without echoes (`modrob_canopen::bus::socketcand`). Clients that never ask (python-can) see
//! nothing new.
//!
//! Two ways to run it:
//! * [`SocketcandServer::run_hub`]: no simulation, a pure relay between clients (for tests).
//! * [`serve_realtime`]: the simulated world advances with the wall clock; frames from TCP clients
//!   enter the bus through a [`SimBusClient`] node (and are relayed to the other TCP clients at
//!   once), every frame on the simulated bus goes to every TCP client, time-stamped with virtual
//!   time (seconds since the start of the simulation).
//!
//! Threads: one acceptor, and per client a reader and a writer. The caller's thread (the
//! simulation) never blocks on a client:
//!
//! * **Outgoing**: every line for a client goes into its bounded queue ([`CLIENT_QUEUE`] lines,
//!   one second of the fastest traffic a 1 Mbit/s bus carries) without waiting and without
//!   allocating; the client's writer thread writes it (kernel send buffer [`SEND_BUFFER`]). A
//!   client whose queue overflows, or whose socket takes nothing for [`STALL_TIMEOUT`], is
//!   disconnected and logged (`warn`) with its address and why; the others and the bus go on.
//! * **Incoming**: the reader cuts the stream with [`protocol::socketcand::Scanner`] (fixed
//!   buffer): bytes before a `<` are discarded at once, an element longer than
//!   [`MAX_ELEMENT`] bytes is refused with `< error element longer than 128 bytes >` and skipped.
//!   Frames wait for the simulation in a bounded queue ([`INCOMING_QUEUE`]); when it is full the
//!   reader waits, and TCP flow control slows that client down.

use std::io::{self, Read, Write};
use std::net::{Shutdown, SocketAddr, TcpListener, TcpStream, ToSocketAddrs};
use std::os::fd::AsRawFd;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, SyncSender, TrySendError};
use std::sync::{Arc, Mutex, MutexGuard};
use std::thread::JoinHandle;
use std::time::{Duration as StdDuration, Instant as StdInstant, SystemTime, UNIX_EPOCH};

use embedded_can::{ExtendedId, Frame, Id, StandardId};
use protocol::socketcand::{MAX_ELEMENT, Piece, Scanner};
use protocol::time::{Duration, Instant};
use protocol::wire::CanFrame;

use crate::world::SimBusClient;

/// Delay between the rawmode `< ok >` and the first frame pushed to a client.
const HANDSHAKE_GRACE: StdDuration = StdDuration::from_millis(10);
/// Lines queued per client before it is dropped: one second of the densest traffic of a
/// 1 Mbit/s bus (0-byte standard frames: 47 bits + 3 bits intermission = 50 µs each, 20 000
/// frames/s; 8-byte frames are ≤ 8 900/s). About 1.6 MB per client, allocated at connection.
pub const CLIENT_QUEUE: usize = 20_000;
/// A client whose socket accepts nothing for this long (it does not read) is dropped.
pub const STALL_TIMEOUT: StdDuration = StdDuration::from_secs(1);
/// Kernel send buffer per client socket, bytes (about 1 200 frame lines; the kernel doubles it
/// for bookkeeping). Fixed, so that what waits for a client is bounded by this plus
/// [`CLIENT_QUEUE`] and a client that stops reading is noticed within [`STALL_TIMEOUT`].
pub const SEND_BUFFER: usize = 64 * 1024;
/// Frames from clients waiting for the simulation thread.
pub const INCOMING_QUEUE: usize = 4096;
/// Longest frame line: `< frame 1FFFFFFF 18446744073709551615.999999 0011223344556677 >`.
const LINE_MAX: usize = 72;

/// A frame sent by one TCP client.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Incoming {
    /// Connection number (unique per server).
    pub client: u64,
    /// The frame.
    pub frame: CanFrame,
}

/// One formatted `< frame … >` line (fixed size: queued without allocating).
#[derive(Clone, Copy)]
struct Line {
    len: u8,
    buf: [u8; LINE_MAX],
}

impl Line {
    fn frame(frame: &CanFrame, ts: StdDuration) -> Line {
        Line::with_keyword("frame", frame, ts)
    }

    /// `< KEYWORD ID SEC.USEC DATA >` (`frame`, or `sent` for an own-frame echo).
    fn with_keyword(keyword: &str, frame: &CanFrame, ts: StdDuration) -> Line {
        struct W<'a>(&'a mut Line);
        impl std::fmt::Write for W<'_> {
            fn write_str(&mut self, s: &str) -> std::fmt::Result {
                let at = usize::from(self.0.len);
                let end = at + s.len();
                if end > LINE_MAX {
                    return Err(std::fmt::Error);
                }
                self.0.buf[at..end].copy_from_slice(s.as_bytes());
                self.0.len = end as u8;
                Ok(())
            }
        }
        let mut l = Line {
            len: 0,
            buf: [0; LINE_MAX],
        };
        // Cannot overflow: LINE_MAX is the longest line.
        let _ = write_frame(&mut W(&mut l), keyword, frame, ts);
        l
    }

    fn bytes(&self) -> &[u8] {
        &self.buf[..usize::from(self.len)]
    }
}

/// What a client's writer thread sends.
enum Out {
    Frame(Line),
    Reply(String),
}

struct Conn {
    id: u64,
    addr: SocketAddr,
    tx: SyncSender<Out>,
    stream: TcpStream,
    /// The client asked for its own frames back (`< ownframes >`).
    own_frames: bool,
}

struct Shared {
    channel: String,
    clients: Mutex<Vec<Conn>>,
    stop: AtomicBool,
    next_id: AtomicU64,
    dropped: AtomicU64,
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
            dropped: AtomicU64::new(0),
        });
        let (tx, rx) = mpsc::sync_channel(INCOMING_QUEUE);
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

    /// Clients disconnected because they fell behind (queue overflow or stalled socket).
    pub fn dropped_clients(&self) -> u64 {
        self.shared.dropped.load(Ordering::Relaxed)
    }

    /// Next frame from a client, waiting at most `timeout`.
    pub fn recv_timeout(&self, timeout: StdDuration) -> Option<Incoming> {
        self.rx.recv_timeout(timeout).ok()
    }

    /// A frame from a client if one is waiting.
    pub fn try_recv(&self) -> Option<Incoming> {
        self.rx.try_recv().ok()
    }

    /// Queues `frame` for every raw-mode client except `except` (its sender), time-stamped `ts`
    /// (since the Unix epoch for a hub, since simulation start for a simulated bus); the sender
    /// gets it as `< sent … >` if it asked for its own frames. Never waits and does not
    /// allocate; a client whose queue is full is disconnected (logged with its address).
    pub fn broadcast(&self, frame: &CanFrame, ts: StdDuration, except: Option<u64>) {
        let line = Line::frame(frame, ts);
        let mut clients = self.shared.clients();
        clients.retain(|c| {
            let out = if Some(c.id) == except {
                if !c.own_frames {
                    return true;
                }
                Line::with_keyword("sent", frame, ts)
            } else {
                line
            };
            match c.tx.try_send(Out::Frame(out)) {
                Ok(()) => true,
                Err(TrySendError::Full(_)) => {
                    log::warn!(
                        "socketcand: dropping client {} ({}): it fell {CLIENT_QUEUE} frames behind (not reading)",
                        c.id,
                        c.addr
                    );
                    self.shared.dropped.fetch_add(1, Ordering::Relaxed);
                    let _ = c.stream.shutdown(Shutdown::Both);
                    false
                }
                // Its writer ended (and said why).
                Err(TrySendError::Disconnected(_)) => false,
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

fn accept_loop(listener: TcpListener, shared: Arc<Shared>, tx: SyncSender<Incoming>) {
    for conn in listener.incoming() {
        if shared.stop.load(Ordering::Relaxed) {
            break;
        }
        let Ok(stream) = conn else { continue };
        let addr = match stream.peer_addr() {
            Ok(a) => a,
            Err(_) => continue,
        };
        let _ = stream.set_nodelay(true);
        set_send_buffer(&stream, SEND_BUFFER);
        let sh = shared.clone();
        let tx = tx.clone();
        let id = shared.next_id.fetch_add(1, Ordering::Relaxed);
        let spawned = std::thread::Builder::new()
            .name(format!("socketcand-client-{id}"))
            .spawn(move || {
                if let Err(e) = serve_client(stream, id, addr, &sh, &tx) {
                    log::info!("socketcand: client {id} ({addr}) closed: {e}");
                }
                sh.clients().retain(|c| c.id != id);
            });
        if let Err(e) = spawned {
            log::warn!("socketcand: cannot spawn client thread for {addr}: {e}");
        }
    }
}

/// Sets `SO_SNDBUF` (best effort: a failure leaves the kernel's default, logged).
fn set_send_buffer(stream: &TcpStream, bytes: usize) {
    let v = libc::c_int::try_from(bytes).unwrap_or(libc::c_int::MAX);
    // SAFETY: `stream` owns a valid socket fd for the duration of the call; `v` is a c_int that
    // lives across it and its size is passed.
    let rc = unsafe {
        libc::setsockopt(
            stream.as_raw_fd(),
            libc::SOL_SOCKET,
            libc::SO_SNDBUF,
            (&v as *const libc::c_int).cast(),
            std::mem::size_of::<libc::c_int>() as libc::socklen_t,
        )
    };
    if rc != 0 {
        log::warn!(
            "socketcand: SO_SNDBUF {bytes}: {}",
            io::Error::last_os_error()
        );
    }
}

/// A client's writer: sends its queue; ends (disconnecting the client) when the socket takes
/// nothing for [`STALL_TIMEOUT`], on a write error, or when the queue's senders are gone.
fn write_loop(
    mut stream: TcpStream,
    rx: Receiver<Out>,
    id: u64,
    addr: SocketAddr,
    shared: &Shared,
) {
    if let Err(e) = stream.set_write_timeout(Some(STALL_TIMEOUT)) {
        log::warn!("socketcand: client {id} ({addr}): cannot set a write timeout: {e}");
        let _ = stream.shutdown(Shutdown::Both);
        return;
    }
    while let Ok(out) = rx.recv() {
        let bytes = match &out {
            Out::Frame(l) => l.bytes(),
            Out::Reply(r) => r.as_bytes(),
        };
        match stream.write_all(bytes) {
            Ok(()) => {}
            Err(e)
                if matches!(
                    e.kind(),
                    io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut
                ) =>
            {
                log::warn!(
                    "socketcand: dropping client {id} ({addr}): it read nothing for {STALL_TIMEOUT:?}"
                );
                shared.dropped.fetch_add(1, Ordering::Relaxed);
                break;
            }
            Err(e) => {
                log::info!("socketcand: client {id} ({addr}): write failed: {e}");
                break;
            }
        }
    }
    let _ = stream.shutdown(Shutdown::Both);
}

#[derive(Clone, Copy, PartialEq, Eq)]
enum State {
    Greeted,
    Opened,
    Raw,
}

/// A client's reader: the handshake, then `send` commands into the incoming queue.
fn serve_client(
    mut stream: TcpStream,
    id: u64,
    addr: SocketAddr,
    shared: &Arc<Shared>,
    tx: &SyncSender<Incoming>,
) -> io::Result<()> {
    let (out, out_rx) = mpsc::sync_channel::<Out>(CLIENT_QUEUE);
    {
        let w = stream.try_clone()?;
        let sh = shared.clone();
        std::thread::Builder::new()
            .name(format!("socketcand-write-{id}"))
            .spawn(move || write_loop(w, out_rx, id, addr, &sh))?;
    }
    let closed = || io::Error::new(io::ErrorKind::BrokenPipe, "writer ended");
    let reply = |text: &str| out.send(Out::Reply(text.to_string())).map_err(|_| closed());
    reply("< hi >")?;
    let mut state = State::Greeted;
    let mut scanner = Scanner::new();
    let mut chunk = [0u8; 4096];
    let mut cmds: Vec<Option<String>> = Vec::with_capacity(64);
    loop {
        let n = stream.read(&mut chunk)?;
        if n == 0 || shared.stop.load(Ordering::Relaxed) {
            return Ok(());
        }
        cmds.clear();
        scanner.feed(&chunk[..n], |p| {
            cmds.push(match p {
                Piece::Element(e) => Some(String::from_utf8_lossy(e).into_owned()),
                Piece::TooLong => None,
            })
        });
        for cmd in cmds.drain(..) {
            let Some(cmd) = cmd else {
                log::info!(
                    "socketcand: client {id} ({addr}): element longer than {MAX_ELEMENT} bytes refused"
                );
                reply(&format!(
                    "< error element longer than {MAX_ELEMENT} bytes >"
                ))?;
                continue;
            };
            let words: Vec<&str> = cmd.split_whitespace().collect();
            match (state, words.as_slice()) {
                (_, ["echo"]) => reply("< echo >")?,
                (State::Greeted, ["open", bus]) => {
                    if *bus == shared.channel {
                        state = State::Opened;
                        reply("< ok >")?;
                    } else {
                        reply("< error could not open bus >")?;
                    }
                }
                (State::Opened, ["rawmode"]) => {
                    state = State::Raw;
                    reply("< ok >")?;
                    std::thread::sleep(HANDSHAKE_GRACE);
                    shared.clients().push(Conn {
                        id,
                        addr,
                        tx: out.clone(),
                        stream: stream.try_clone()?,
                        own_frames: false,
                    });
                }
                (State::Raw, ["ownframes"]) => {
                    for c in shared.clients().iter_mut().filter(|c| c.id == id) {
                        c.own_frames = true;
                    }
                    reply("< ok >")?;
                }
                (State::Raw, ["send", rest @ ..]) => match parse_send(rest) {
                    Ok(frame) => {
                        if tx.send(Incoming { client: id, frame }).is_err() {
                            return Ok(());
                        }
                    }
                    Err(e) => reply(&format!("< error {e} >"))?,
                },
                _ => reply("< error unknown command >")?,
            }
        }
    }
}

/// Parses the words after `send`: `ID DLC B0 …` (all hex).
pub fn parse_send(words: &[&str]) -> Result<CanFrame, SendError> {
    let [id_txt, dlc_txt, bytes @ ..] = words else {
        return Err(SendError::Missing);
    };
    let word = |w: &str| w.chars().take(LINE_MAX).collect::<String>();
    let raw = u32::from_str_radix(id_txt, 16).map_err(|_| SendError::Identifier(word(id_txt)))?;
    let id: Id = if id_txt.len() <= 3 {
        StandardId::new(raw as u16)
            .filter(|_| raw <= 0x7FF)
            .map(Id::Standard)
            .ok_or_else(|| SendError::StandardTooLarge(word(id_txt)))?
    } else {
        ExtendedId::new(raw)
            .map(Id::Extended)
            .ok_or_else(|| SendError::ExtendedTooLarge(word(id_txt)))?
    };
    let dlc = usize::from_str_radix(dlc_txt, 16)
        .ok()
        .filter(|d| *d <= 8)
        .ok_or_else(|| SendError::Dlc(word(dlc_txt)))?;
    if bytes.len() != dlc {
        return Err(SendError::Length {
            dlc,
            bytes: bytes.len(),
        });
    }
    let mut data = [0u8; 8];
    for (i, b) in bytes.iter().enumerate() {
        data[i] = u8::from_str_radix(b, 16).map_err(|_| SendError::Byte {
            index: i,
            word: word(b),
        })?;
    }
    CanFrame::new(id, &data[..dlc]).ok_or(SendError::Frame)
}

/// Why [`parse_send`] refused a `send` command (the offending word quoted, at most a line long).
#[derive(Clone, Debug, PartialEq, Eq, thiserror::Error)]
pub enum SendError {
    /// Fewer than two words.
    #[error("send needs ID DLC [bytes]")]
    Missing,
    /// The identifier is not hex.
    #[error("bad identifier '{0}'")]
    Identifier(String),
    /// A 1–3 digit identifier above 0x7FF.
    #[error("standard identifier '{0}' > 7FF")]
    StandardTooLarge(String),
    /// A longer identifier above 0x1FFFFFFF.
    #[error("extended identifier '{0}' > 1FFFFFFF")]
    ExtendedTooLarge(String),
    /// The DLC is not a hex digit 0..=8.
    #[error("bad DLC '{0}' (0..=8)")]
    Dlc(String),
    /// The number of data bytes differs from the DLC.
    #[error("DLC {dlc} but {bytes} data bytes")]
    Length {
        /// The DLC given.
        dlc: usize,
        /// Data bytes given.
        bytes: usize,
    },
    /// A data byte is not hex (0-based index).
    #[error("bad data byte {index}: '{word}'")]
    Byte {
        /// Index of the byte, from 0.
        index: usize,
        /// The word given.
        word: String,
    },
    /// The frame could not be built.
    #[error("bad frame")]
    Frame,
}

/// `< frame ID SEC.USEC DATA >` for `frame` at `ts`.
pub fn format_frame(frame: &CanFrame, ts: StdDuration) -> String {
    let mut s = String::with_capacity(LINE_MAX);
    let _ = write_frame(&mut s, "frame", frame, ts);
    s
}

fn write_frame(
    w: &mut impl std::fmt::Write,
    keyword: &str,
    frame: &CanFrame,
    ts: StdDuration,
) -> std::fmt::Result {
    if frame.is_extended() {
        write!(w, "< {keyword} {:08X} ", frame.raw_id())?;
    } else {
        write!(w, "< {keyword} {:03X} ", frame.raw_id())?;
    }
    write!(w, "{}.{:06} ", ts.as_secs(), ts.subsec_micros())?;
    for b in frame.payload() {
        write!(w, "{b:02X}")?;
    }
    w.write_str(" >")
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
