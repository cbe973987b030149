//! The cyclic exchange of [`CyclicMaster`]: one control period, and the drive-state changes
//! (quick stop, enable, stop).

use protocol::emcy::Emcy;
use protocol::pdo::TorqueGroup;
use protocol::profile;
use protocol::record::JointType;
use protocol::time::{Duration, Instant};
use protocol::wire::CanFrame;
use protocol::wire::bit_time::frame_bits;

use super::configure::enable_all;
use super::sdo::{Sdo, zero_feed};
use super::{CycleBudget, CycleStats, CyclicError, CyclicMaster, Group, JointSample, TpdoLayout};
use crate::bus::CanBus;

/// Total time bound of [`CyclicMaster::stop`], bus clock: well inside the 1 s in which a
/// signal must end `modrob bus` (a healthy arm comes to rest in a few ms).
pub const STOP_BOUND: Duration = Duration::from_millis(600);
use crate::commission::link::Link;

impl CyclicMaster {
    /// Number of joints.
    pub fn dof(&self) -> usize {
        self.joints.len()
    }

    /// Control period.
    pub fn period(&self) -> Duration {
        self.period
    }

    /// The TPDO layout in use.
    pub fn layout(&self) -> TpdoLayout {
        self.layout
    }

    /// The computed per-cycle budget of the chosen layout.
    pub fn budget(&self) -> CycleBudget {
        self.budget
    }

    /// Counters so far.
    pub fn stats(&self) -> CycleStats {
        self.stats
    }

    /// Node-IDs of the joints, in joint order.
    pub fn joint_nodes(&self) -> impl Iterator<Item = u8> + '_ {
        self.joints.iter().map(|j| j.node.get())
    }

    /// Encoder resolution of joint `j`: one count, rad (m for prismatic).
    pub fn resolution(&self, j: usize) -> f64 {
        let jt = &self.joints[j];
        match jt.joint_type {
            JointType::Revolute => core::f64::consts::TAU / f64::from(jt.counts_per_rev),
            JointType::Prismatic => 1.0 / f64::from(jt.counts_per_rev),
        }
    }

    /// Torque frames per cycle.
    pub fn torque_frames(&self) -> usize {
        self.groups.len()
    }

    /// A sample buffer of the right size for [`Self::cycle`].
    pub fn sample_buffer(&self) -> JointSample {
        let n = self.joints.len();
        JointSample {
            time: self.next_sync,
            q: vec![0.0; n],
            dq: vec![0.0; n],
            has_velocity: self.layout == TpdoLayout::PositionVelocity,
            counts: vec![0; n],
            stale: vec![true; n],
        }
    }

    /// The ‰ value sent for `tau` N·m on joint `j` (module docs: rounding and clamping).
    pub fn permille(&self, j: usize, tau: f64) -> i16 {
        let jt = &self.joints[j];
        profile::permille_from_nm(tau, jt.rated_nm).clamp(-jt.max_permille, jt.max_permille)
    }

    /// The largest ‰ command of joint `j` (the record's torque limit in ‰ of rated torque).
    pub fn max_permille(&self, j: usize) -> i16 {
        self.joints[j].max_permille
    }

    /// Rated torque of joint `j`, N·m (the unit of the ‰ commands is 1/1000 of it).
    pub fn rated_torque(&self, j: usize) -> f64 {
        self.joints[j].rated_nm
    }

    fn count(&mut self, f: &CanFrame) {
        self.stats.bits += u64::from(frame_bits(f, false));
    }

    fn send<B: CanBus + ?Sized>(&mut self, bus: &mut B, f: &CanFrame) -> Result<(), CyclicError> {
        bus.send(f)?;
        self.stats.frames_sent += 1;
        self.count(f);
        Ok(())
    }

    /// Watches the heartbeats of `modules` (node-ID, serial; every module of the arm, links
    /// included) from `now` on: module docs, "Heartbeat watch". `timeout` is typically three
    /// producer periods.
    pub fn watch_heartbeats(&mut self, modules: &[(u8, u32)], timeout: Duration, now: Instant) {
        let mut w = super::HeartbeatWatch {
            timeout,
            index: [0; 128],
            nodes: Vec::with_capacity(modules.len()),
        };
        for &(node, serial) in modules {
            if let Some(id) = protocol::cob::NodeId::new(node)
                && w.index[usize::from(node)] == 0
                && w.nodes.len() < 255
            {
                w.nodes.push((id, serial, now));
                w.index[usize::from(node)] = w.nodes.len() as u8;
            }
        }
        self.hb_watch = Some(Box::new(w));
    }

    /// After an SDO phase (heartbeats were consumed by it): the watch starts over at `now`.
    fn rearm_watch(&mut self, now: Instant) {
        if let Some(w) = &mut self.hb_watch {
            w.nodes.iter_mut().for_each(|n| n.2 = now);
        }
    }

    /// Silent modules (module docs).
    fn check_watch(&self, now: Instant) -> Result<(), CyclicError> {
        let Some(w) = &self.hb_watch else {
            return Ok(());
        };
        for &(node, serial, last) in &w.nodes {
            let silent = now - last;
            if silent > w.timeout {
                return Err(CyclicError::HeartbeatLost {
                    node: node.get(),
                    serial,
                    silent_ms: silent.as_millis() as u64,
                    timeout_ms: w.timeout.as_millis() as u64,
                });
            }
        }
        Ok(())
    }

    /// A frame outside the collection window: late TPDOs are counted, an EMCY (error code ≠ 0)
    /// of a joint is an error, a watched module's heartbeat is checked (module docs),
    /// everything else is ignored.
    fn other_frame(&mut self, f: &CanFrame, now: Instant) -> Result<(), CyclicError> {
        if let (Some(w), Some(id)) = (&mut self.hb_watch, f.cob_id())
            && (0x701..=0x77F).contains(&id)
            && let [state, ..] = f.payload()
        {
            let node = (id - 0x700) as u8;
            let k = w.index[usize::from(node)];
            if k != 0 {
                let entry = &mut w.nodes[usize::from(k - 1)];
                entry.2 = now;
                let serial = entry.1;
                if *state == 0x00 {
                    return Err(CyclicError::NodeReset { node, serial });
                }
                if self.node_joint[usize::from(node)] != 0 && *state != 0x05 {
                    return Err(CyclicError::NodeState {
                        node,
                        serial,
                        state: *state,
                    });
                }
            }
        }
        if let Some((node, e)) = Emcy::parse(f) {
            let j = self.node_joint[usize::from(node.get())];
            if j != 0 && e.error_code != 0 {
                return Err(CyclicError::Emcy {
                    node: node.get(),
                    serial: self.joints[usize::from(j - 1)].serial,
                    code: e.error_code,
                    register: e.error_register,
                    vendor: e.vendor,
                });
            }
        }
        Ok(())
    }

    /// One control period on the master's own SYNC grid (module docs): sends `tau` (N·m, one
    /// per joint), waits for the period's start `t_k`, sends SYNC, collects the TPDOs until all
    /// arrived or `t_k + T`, writes the sampled state into `out`. Validates `tau` before
    /// sending anything. Allocates nothing. For a bus in virtual time (waiting advances the
    /// simulation) and callers that let the master set the pace.
    pub fn cycle<B: CanBus + ?Sized>(
        &mut self,
        bus: &mut B,
        tau: &[f64],
        out: &mut JointSample,
    ) -> Result<(), CyclicError> {
        self.exchange(bus, tau, out, None)
    }

    /// One control period paced by the caller (the real-time bus-cycle process, which sleeps
    /// until its own absolute deadlines on `CLOCK_MONOTONIC`): frames already received are
    /// handled without waiting, `tau` goes out at once, SYNC follows as soon as the torque
    /// frames can have had the bus (their worst-case bit time, so SYNC — COB-ID 0x080 — cannot
    /// overtake them in arbitration), and the TPDOs are collected until all arrived or
    /// `collect` after SYNC. The SYNC period is then the caller's period; its jitter is the
    /// caller's wake-up jitter. Allocates nothing.
    pub fn cycle_now<B: CanBus + ?Sized>(
        &mut self,
        bus: &mut B,
        tau: &[f64],
        out: &mut JointSample,
        collect: Duration,
    ) -> Result<(), CyclicError> {
        self.exchange(bus, tau, out, Some(collect))
    }

    /// `collect`: `None` = own grid ([`Self::cycle`]), `Some(w)` = SYNC now, collect for `w`.
    fn exchange<B: CanBus + ?Sized>(
        &mut self,
        bus: &mut B,
        tau: &[f64],
        out: &mut JointSample,
        collect: Option<Duration>,
    ) -> Result<(), CyclicError> {
        let n = self.joints.len();
        if tau.len() != n {
            return Err(CyclicError::TorqueLength {
                expected: n,
                got: tau.len(),
            });
        }
        if out.q.len() != n || out.dq.len() != n || out.stale.len() != n || out.counts.len() != n {
            return Err(CyclicError::SampleSize {
                expected: n,
                got: out.q.len(),
            });
        }
        if let Some((j, &value)) = tau.iter().enumerate().find(|(_, t)| !t.is_finite()) {
            return Err(CyclicError::NonFiniteTorque {
                joint: j,
                node: self.joints[j].node.get(),
                value,
            });
        }
        let bits0 = self.stats.bits;
        let frames0 = self.stats.frames_sent + self.stats.frames_received;
        // (1) Torques now: the modules hold them until the next SYNC. Sent before waiting so they
        // are on the wire before SYNC (SYNC 0x080 would win arbitration against 0x2xx if both
        // were queued together, and the torques would wait one more period).
        let call = bus.now();
        if collect.is_some() {
            // Caller-paced: the period starts now; frames that came in since the last call are
            // handled by the receive loop below (late TPDOs, EMCY).
            self.next_sync = call;
        }
        let mut rpdo_bits = 0u32;
        for g in 0..self.groups.len() {
            let Group { cob_id, first, len } = self.groups[g];
            let mut p = [0i16; TorqueGroup::JOINTS_PER_FRAME];
            for (s, slot) in p.iter_mut().enumerate().take(len) {
                *slot = self.permille(first + s, tau[first + s]);
            }
            if let Some(f) = TorqueGroup::encode(cob_id, &p[..len]) {
                rpdo_bits += frame_bits(&f, true);
                self.send(bus, &f)?;
            }
        }
        // Earliest SYNC: after the torque frames had the bus (worst-case bits at the bit rate).
        let rpdo_us =
            (u64::from(rpdo_bits) * 1_000_000).div_ceil(u64::from(self.opts.bitrate.max(1)));
        let earliest = call + Duration::from_micros(rpdo_us);
        if earliest > self.next_sync {
            if collect.is_none() {
                self.stats.overruns += 1;
            }
            self.next_sync = earliest;
        }
        // (2) Until the period starts.
        while let Some(f) = bus.recv(self.next_sync)? {
            self.stats.frames_received += 1;
            self.count(&f);
            if let Some(id) = f.cob_id()
                && (0x181..=0x1FF).contains(&id)
                && self.node_joint[usize::from(id - 0x180)] != 0
            {
                // Before the first cycle: answers to the watchdog feed of `configure`.
                if self.stats.cycles > 0 {
                    self.stats.late_tpdos += 1;
                }
            } else {
                self.other_frame(&f, bus.now())?;
            }
        }
        let t_sync = bus.now().max(self.next_sync);
        // (3) Heartbeat when due, SYNC.
        if t_sync >= self.next_heartbeat {
            let hb = self.heartbeat;
            self.send(bus, &hb)?;
            self.next_heartbeat = if t_sync >= self.next_heartbeat + self.heartbeat_period {
                t_sync + self.heartbeat_period
            } else {
                self.next_heartbeat + self.heartbeat_period
            };
        }
        let sync = self.sync;
        self.send(bus, &sync)?;
        // (4) Collect.
        self.received.iter_mut().for_each(|r| *r = false);
        let deadline = t_sync + collect.unwrap_or(self.period);
        let mut left = n;
        let want = self.layout.bytes();
        while left > 0 {
            let Some(f) = bus.recv(deadline)? else { break };
            self.stats.frames_received += 1;
            self.count(&f);
            let Some(id) = f.cob_id() else { continue };
            let j = if (0x181..=0x1FF).contains(&id) {
                self.node_joint[usize::from(id - 0x180)]
            } else {
                0
            };
            if j == 0 {
                self.other_frame(&f, bus.now())?;
                continue;
            }
            let j = usize::from(j - 1);
            let p = f.payload();
            if p.len() < want || self.received[j] {
                continue;
            }
            let jt = &self.joints[j];
            let counts = i32::from_le_bytes([p[0], p[1], p[2], p[3]]);
            let scale = match jt.joint_type {
                JointType::Revolute => core::f64::consts::TAU / f64::from(jt.counts_per_rev),
                JointType::Prismatic => 1.0 / f64::from(jt.counts_per_rev),
            };
            out.counts[j] = counts;
            out.q[j] = f64::from(counts) * scale;
            if want == 8 {
                let v = i32::from_le_bytes([p[4], p[5], p[6], p[7]]);
                out.dq[j] = f64::from(v) * scale;
            }
            out.stale[j] = false;
            self.received[j] = true;
            left -= 1;
            let dt = (bus.now() - t_sync).as_micros() as u64;
            self.stats.max_collect_us = self.stats.max_collect_us.max(dt);
        }
        self.check_watch(bus.now())?;
        out.time = t_sync;
        out.has_velocity = want == 8;
        self.next_sync = t_sync + self.period;
        self.stats.cycles += 1;
        self.stats.last_cycle_bits = (self.stats.bits - bits0) as u32;
        self.stats.last_cycle_frames =
            (self.stats.frames_sent + self.stats.frames_received - frames0) as u32;
        for j in 0..n {
            if self.received[j] {
                self.joints[j].misses = 0;
                continue;
            }
            out.stale[j] = true;
            self.stats.missed_tpdos += 1;
            self.joints[j].misses += 1;
            if self.joints[j].misses > self.opts.max_consecutive_misses {
                return Err(CyclicError::MissedTpdos {
                    node: self.joints[j].node.get(),
                    serial: self.joints[j].serial,
                    misses: self.joints[j].misses,
                });
            }
        }
        Ok(())
    }

    fn sdo<'b, B: CanBus + ?Sized>(&self, bus: &'b mut B) -> Sdo<'b, B> {
        Sdo {
            link: Link::with_bitrate(bus, self.opts.bitrate),
            cfg: self.opts.sdo,
            heartbeat: Some((self.heartbeat, self.heartbeat_period, self.next_heartbeat)),
            feed: Some((
                zero_feed(&self.groups, self.sync),
                self.period,
                Instant::ZERO,
            )),
        }
    }

    /// Safe torque without leaving the cycle: zero torque (RPDOs + SYNC, repeated at the period
    /// while the SDO transfers run), then on every joint CiA 402 quick stop (controlword 0x02,
    /// transition 11) and disable voltage (0x00, transition 12: the firmware does not end a quick
    /// stop by itself, and an enabled drive without commands would fault on its deadline) — the
    /// drives disable and brake; NMT stays operational, so SYNC/TPDO sampling goes on through
    /// [`Self::cycle`] (its torques are then ignored by the disabled drives). SDO exchanges: not
    /// a real-time call. Tries every joint; returns the first error. Takes at most
    /// [`STOP_BOUND`] (bus clock) whatever the modules do.
    pub fn quick_stop<B: CanBus + ?Sized>(&mut self, bus: &mut B) -> Result<(), CyclicError> {
        let mut s = self.sdo(bus);
        s.link.bound("quick stop".into(), STOP_BOUND);
        let mut first = None;
        for jt in &self.joints {
            for cw in [0x02u16, 0x00] {
                if let Err(e) = s.write(
                    jt.node,
                    jt.serial,
                    profile::CONTROLWORD,
                    0,
                    &cw.to_le_bytes(),
                ) && first.is_none()
                {
                    first = Some(e);
                }
            }
        }
        self.next_heartbeat = s.heartbeat.map_or(self.next_heartbeat, |h| h.2);
        let now = s.link.now();
        self.rearm_watch(now);
        first.map_or(Ok(()), Err)
    }

    /// Re-enables every drive after [`Self::quick_stop`] or a fault: fault reset (controlword
    /// 0x80), then shutdown → switch on → enable operation, statusword checked as in
    /// [`super::configure`]. On error every joint is disabled again (controlword 0). Takes at
    /// most `configure_per_joint` per joint, plus [`STOP_BOUND`] for disabling again after an
    /// error (bus clock), whatever the modules do.
    pub fn enable<B: CanBus + ?Sized>(&mut self, bus: &mut B) -> Result<(), CyclicError> {
        let mut s = self.sdo(bus);
        s.link.bound(
            "enabling the drives".into(),
            self.opts.configure_per_joint * self.joints.len() as u32,
        );
        let r = (|| {
            for jt in &self.joints {
                s.write(
                    jt.node,
                    jt.serial,
                    profile::CONTROLWORD,
                    0,
                    &0x00u16.to_le_bytes(),
                )?;
                s.write(
                    jt.node,
                    jt.serial,
                    profile::CONTROLWORD,
                    0,
                    &0x80u16.to_le_bytes(),
                )?;
            }
            enable_all(&mut s, &self.joints)
        })();
        if r.is_err() {
            s.link.bound("disabling the drives".into(), STOP_BOUND);
            for jt in &self.joints {
                let _ = s.write(
                    jt.node,
                    jt.serial,
                    profile::CONTROLWORD,
                    0,
                    &0u16.to_le_bytes(),
                );
            }
        }
        self.next_heartbeat = s.heartbeat.map_or(self.next_heartbeat, |h| h.2);
        let now = s.link.now();
        self.rearm_watch(now);
        for jt in &mut self.joints {
            jt.misses = 0;
        }
        r
    }

    /// Brings the arm to rest: zero torque (RPDOs + SYNC), CiA 402 quick stop (controlword
    /// 0x02) then disable voltage (0x00), the host heartbeat consumer off (0x1016:1 = 0), NMT
    /// pre-operational. Tries every joint even when one fails; returns the first error. Takes at
    /// most [`STOP_BOUND`] (bus clock) whatever the modules do.
    pub fn stop<B: CanBus + ?Sized>(&mut self, bus: &mut B) -> Result<(), CyclicError> {
        let zeros = [0i16; TorqueGroup::JOINTS_PER_FRAME];
        for g in 0..self.groups.len() {
            let Group { cob_id, len, .. } = self.groups[g];
            if let Some(f) = TorqueGroup::encode(cob_id, &zeros[..len]) {
                self.send(bus, &f)?;
            }
        }
        let sync = self.sync;
        self.send(bus, &sync)?;
        let mut s = self.sdo(bus);
        // Bounded whatever the modules do (a signal must end the process within 1 s): past the
        // bound the remaining writes fail at once; the NMT pre-operational frames below are sent
        // in any case, and the host heartbeat stops, which faults every drive whose consumer
        // entry could not be cleared.
        s.link.bound("bringing the arm to rest".into(), STOP_BOUND);
        let mut first: Option<CyclicError> = None;
        for jt in &self.joints {
            let r = (|| {
                s.write(
                    jt.node,
                    jt.serial,
                    profile::CONTROLWORD,
                    0,
                    &0x02u16.to_le_bytes(),
                )?;
                s.write(
                    jt.node,
                    jt.serial,
                    profile::CONTROLWORD,
                    0,
                    &0x00u16.to_le_bytes(),
                )?;
                s.write(
                    jt.node,
                    jt.serial,
                    profile::CONSUMER_HEARTBEAT,
                    1,
                    &0u32.to_le_bytes(),
                )
            })();
            if let Err(e) = r
                && first.is_none()
            {
                first = Some(e);
            }
        }
        for jt in &self.joints {
            s.link.nmt(0x80, Some(jt.node))?;
        }
        first.map_or(Ok(()), Err)
    }
}
