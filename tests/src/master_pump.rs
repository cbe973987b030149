//! A pump loop driving `protocol::master::Master` over a simulated assembly in virtual time —
//! test code, the shape every bus backend takes: hand out frames, sleep until the next
//! deadline or frame, feed it back. The master itself knows nothing about virtual time.

use protocol::master::{Config, Event, Master};
use protocol::time::{Duration, Instant};
use protocol::wire::CanFrame;
use sim::assembly::SimAssembly;

/// What one run produced.
#[derive(Debug, Default)]
pub struct Run {
    /// Virtual time of `commission` (the NMT reset enters the host's mailbox on an idle bus).
    pub start: Instant,
    /// Every event with the virtual time it was polled.
    pub events: Vec<(Instant, Event)>,
    /// Frames the master handed out.
    pub sent: u64,
    /// Frames the host received.
    pub received: u64,
    /// Virtual time when the run ended (final event, or the limit).
    pub end: Instant,
    /// The run reached `limit` without a final event.
    pub hung: bool,
}

impl Run {
    /// The final event (`Commissioned` or `Failed`), if any.
    pub fn outcome(&self) -> Option<&Event> {
        self.events.iter().map(|(_, e)| e).rfind(|e| is_final(e))
    }
}

fn is_final(e: &Event) -> bool {
    matches!(
        e,
        Event::Commissioned { .. } | Event::Configured { .. } | Event::Failed(_)
    )
}

/// Runs `master.commission(now, cfg)` on `asm` until the final event or `limit` of virtual time.
pub fn commission<const N: usize>(
    asm: &mut SimAssembly,
    master: &mut Master<N>,
    cfg: Config,
    limit: Duration,
) -> Run {
    run(
        asm,
        master,
        limit,
        |m, now| m.commission(now, cfg),
        |_, _| {},
    )
}

/// Runs `start(master, now)` on `asm` until the final event (`Commissioned`, `Configured`,
/// `Failed`) or `limit` of virtual time; `hook` sees every event as it is polled (to inject a
/// fault at a given point of the sequence).
pub fn run<const N: usize>(
    asm: &mut SimAssembly,
    master: &mut Master<N>,
    limit: Duration,
    start: impl FnOnce(&mut Master<N>, Instant),
    mut hook: impl FnMut(&mut SimAssembly, &Event),
) -> Run {
    let mut run = Run {
        start: asm.now(),
        ..Run::default()
    };
    let stop = run.start + limit;
    start(master, run.start);
    let mut backlog: Option<CanFrame> = None;
    loop {
        let client = asm.client();
        let now = client.now();
        // Hand out frames; a full send queue keeps the rest for the next turn.
        while let Some(f) = backlog.take().or_else(|| master.poll_transmit(now)) {
            if client.send(&f).is_err() {
                backlog = Some(f);
                break;
            }
            run.sent += 1;
        }
        let mut hooked = false;
        while let Some(e) = master.poll_event() {
            let last = is_final(&e);
            hook(asm, &e);
            hooked = true;
            run.events.push((now, e));
            if last {
                run.end = now;
                return run;
            }
        }
        if hooked {
            // The hook may have changed the assembly: hand out what the master has first.
            continue;
        }
        let client = asm.client();
        if now >= stop {
            run.end = now;
            run.hung = true;
            return run;
        }
        let mut deadline = master.poll_timeout().unwrap_or(stop).min(stop);
        if backlog.is_some() {
            // Retry the send soon (bounded: the queue drains at bus speed).
            deadline = deadline.min(now + Duration::from_micros(50));
        }
        match client.recv(deadline) {
            Ok(Some(f)) => {
                run.received += 1;
                master.handle_frame(client.now(), &f);
            }
            Ok(None) => master.handle_timeout(client.now()),
            Err(_) => master.handle_timeout(client.now()),
        }
    }
}
