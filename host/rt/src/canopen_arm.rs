//! [`CanopenArm`]: the cyclic CANopen master as the arm side ([`ArmSide`]) of the real-time
//! bus-cycle process (`crate`): one [`ArmSide::exchange`] = one [`CyclicMaster::cycle`].
//!
//! * `Apply`: the torque goes out in this cycle's RPDOs (applied by the modules at the next
//!   SYNC, see [`super`]); drives that are quick-stopped (as they are from
//!   [`CanopenArm::new`] on) are enabled first ([`CyclicMaster::enable`], SDO — a non-real-time
//!   transition: that one cycle overruns).
//! * `Hold`: the last applied torque again.
//! * `Brake`: on the first `Brake` after torque, [`CyclicMaster::quick_stop`] (zero torque,
//!   CiA 402 quick stop → the drives disable and brake); SYNC/TPDO sampling goes on.
//!
//! Pacing ([`MasterPacing`]): on a bus with a wall clock the bus-cycle process owns the pace
//! (it sleeps until absolute deadlines) and each exchange sends SYNC at once
//! ([`CyclicMaster::cycle_now`]); on the in-process simulated bus (virtual time) the master's
//! own SYNC grid ([`CyclicMaster::cycle`]) advances the simulation by exactly one period per
//! exchange, so simulated time keeps step with the loop's wall-clock cycles.
//!
//! State out: `q` from the TPDOs (rad); `dq` from the TPDO velocity when mapped, else from the
//! paper's kinematic Kalman filter over the sampled positions (rad/s); status bits
//! `JOINT_BRAKED` while braked, `JOINT_SATURATED` when the ‰ command hit the record's torque
//! limit, `JOINT_FAULT` for a joint whose TPDO is stale this cycle. No allocation per cycle.

use anyhow::Context;

use crate::arm_side::ArmSide;
use crate::gate::Actuation;
use crate::payload::{
    ArmHealth, JOINT_BRAKED, JOINT_FAULT, JOINT_SATURATED, JointState, MAX_JOINTS, MAX_MODULES,
    NMT_UNKNOWN,
};
use modrob_canopen::bus::CanBus;
use modrob_canopen::cyclic::{CyclicMaster, JointSample};
use modrob_model::control::{KalmanTuning, KinematicKalmanFilter};

/// Who sets the SYNC pace of a [`CanopenArm`] (module docs).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum MasterPacing {
    /// The master's SYNC grid on the bus clock: for a bus in virtual time.
    OwnGrid,
    /// SYNC at every exchange, TPDOs collected for at most this long after SYNC: for a bus with
    /// a wall clock, paced by the caller.
    Caller {
        /// Collection window after SYNC.
        collect: protocol::time::Duration,
    },
}

/// A configured CANopen arm on bus `B`.
pub struct CanopenArm<B: CanBus> {
    bus: B,
    master: CyclicMaster,
    pacing: MasterPacing,
    sample: JointSample,
    name: String,
    tau: [f64; MAX_JOINTS],
    kalman: Option<KinematicKalmanFilter>,
    braked: bool,
}

impl<B: CanBus> CanopenArm<B> {
    /// Wraps a master from [`modrob_canopen::cyclic::configure`] on `bus` and quick-stops the drives at once
    /// ([`CyclicMaster::quick_stop`]: disabled, braked): the arm starts braked, as the bus-cycle
    /// process's *ready* state says, and no enabled drive waits for torque while the caller
    /// sets up (an enabled drive without commands faults on its command deadline). The first
    /// `Apply` enables them. At most [`MAX_JOINTS`] joints.
    pub fn new(
        name: &str,
        mut bus: B,
        mut master: CyclicMaster,
        pacing: MasterPacing,
    ) -> anyhow::Result<Self> {
        if master.dof() > MAX_JOINTS {
            anyhow::bail!(
                "{name}: {} joints, the real-time services carry at most {MAX_JOINTS}",
                master.dof()
            );
        }
        let sample = master.sample_buffer();
        // Position-only TPDOs: velocity from the paper's kinematic Kalman filter over the
        // sampled positions (one filter per joint, the encoder resolution as measurement
        // noise), not a noisy backward difference.
        let kalman = if sample.has_velocity {
            None
        } else {
            let tuning: Vec<KalmanTuning> = (0..master.dof())
                .map(|j| {
                    KalmanTuning::new(
                        master.resolution(j),
                        modrob_model::control::kalman::DEFAULT_JERK_PSD,
                    )
                })
                .collect();
            Some(
                KinematicKalmanFilter::new(master.period().as_secs_f64(), &tuning)
                    .with_context(|| format!("velocity filter of {name}"))?,
            )
        };
        master
            .quick_stop(&mut bus)
            .with_context(|| format!("braking {name} after configuration"))?;
        Ok(CanopenArm {
            bus,
            master,
            pacing,
            sample,
            name: name.to_string(),
            tau: [0.0; MAX_JOINTS],
            kalman,
            braked: true,
        })
    }

    /// The master (statistics, layout).
    pub fn master(&self) -> &CyclicMaster {
        &self.master
    }

    /// The bus (e.g. the simulated assembly, for its plant).
    pub fn bus(&self) -> &B {
        &self.bus
    }

    /// The bus, mutable (e.g. to script a fault into the simulated assembly).
    pub fn bus_mut(&mut self) -> &mut B {
        &mut self.bus
    }

    /// Tries to stop the arm ([`CyclicMaster::stop`]; modules that are gone fail, the others are
    /// stopped) and returns the bus with the outcome — for re-commissioning after a change.
    pub fn release(mut self) -> (B, anyhow::Result<()>) {
        let r = self
            .master
            .stop(&mut self.bus)
            .with_context(|| format!("stopping {}", self.name));
        (self.bus, r)
    }

    /// Stops the arm (zero torque, quick stop, disable, NMT pre-operational) and returns the bus.
    pub fn shutdown(mut self) -> anyhow::Result<B> {
        self.master
            .stop(&mut self.bus)
            .with_context(|| format!("stopping {}", self.name))?;
        Ok(self.bus)
    }
}

impl<B: CanBus> ArmSide for CanopenArm<B> {
    fn dof(&self) -> usize {
        self.master.dof()
    }

    fn describe(&self) -> String {
        format!("canopen {}", self.name)
    }

    fn exchange(
        &mut self,
        actuation: Actuation,
        tau: &[f64],
        out: &mut JointState,
    ) -> anyhow::Result<()> {
        let n = self.master.dof();
        match actuation {
            Actuation::Apply => {
                if tau.len() < n {
                    anyhow::bail!("{}: {} torques for {n} joints", self.name, tau.len());
                }
                if self.braked {
                    self.master
                        .enable(&mut self.bus)
                        .with_context(|| format!("re-enabling {}", self.name))?;
                    self.braked = false;
                }
                self.tau[..n].copy_from_slice(&tau[..n]);
            }
            Actuation::Hold => {}
            Actuation::Brake => {
                if !self.braked {
                    self.master
                        .quick_stop(&mut self.bus)
                        .with_context(|| format!("quick stop of {}", self.name))?;
                    self.braked = true;
                }
                self.tau[..n].iter_mut().for_each(|t| *t = 0.0);
            }
        }
        match self.pacing {
            MasterPacing::OwnGrid => {
                self.master
                    .cycle(&mut self.bus, &self.tau[..n], &mut self.sample)
            }
            MasterPacing::Caller { collect } => {
                self.master
                    .cycle_now(&mut self.bus, &self.tau[..n], &mut self.sample, collect)
            }
        }
        .with_context(|| format!("bus cycle of {}", self.name))?;
        if let Some(kf) = &mut self.kalman {
            kf.update(&self.sample.q[..n])
                .with_context(|| format!("velocity filter of {}", self.name))?;
        }
        for j in 0..n {
            out.q[j] = self.sample.q[j];
            out.dq[j] = match &self.kalman {
                Some(kf) => kf.velocity()[j],
                None => self.sample.dq[j],
            };
            let mut s = 0;
            if self.braked {
                s |= JOINT_BRAKED;
            }
            if self.sample.stale[j] {
                s |= JOINT_FAULT;
            }
            let p = self.master.permille(j, self.tau[j]);
            if !self.braked && p.unsigned_abs() >= self.master.max_permille(j).unsigned_abs() {
                s |= JOINT_SATURATED;
            }
            out.status[j] = s;
        }
        out.n = n as u32;
        out.t_ns = self.sample.time.as_micros() * 1000;
        Ok(())
    }

    /// The master's health table ([`CyclicMaster::health`]): ages on the bus clock, the EMCY
    /// time moved onto `CLOCK_MONOTONIC` by its age (exact for a wall-clock bus; for the
    /// simulated bus in virtual time the age is virtual).
    fn health(&self, out: &mut ArmHealth) {
        let now = self.bus.now();
        let mono = crate::clock::now_ns();
        let table = self.master.health();
        let n = table.len().min(MAX_MODULES);
        for (o, m) in out.modules.iter_mut().zip(&table[..n]) {
            o.serial = m.serial;
            o.node = m.node;
            o.nmt_state = m.nmt_state.map_or(NMT_UNKNOWN, |s| s.code());
            o.heartbeat_lost = u8::from(m.lost);
            o.boot_ups = m.boot_ups;
            o.heartbeat_age_us = m
                .last_heartbeat
                .map_or(u64::MAX, |t| micros(now.saturating_duration_since(t)));
            o.emcy_count = m.emcy_count;
            match m.last_emcy {
                Some((t, e)) => {
                    o.emcy_code = e.error_code;
                    o.emcy_register = e.error_register;
                    let age_ns = micros(now.saturating_duration_since(t)).saturating_mul(1000);
                    o.emcy_mono_ns = mono.saturating_sub(age_ns).max(1);
                }
                None => {
                    o.emcy_code = 0;
                    o.emcy_register = 0;
                    o.emcy_mono_ns = 0;
                }
            }
        }
        out.n = n as u32;
    }
}

/// `d` in whole µs, saturating.
fn micros(d: protocol::time::Duration) -> u64 {
    u64::try_from(d.as_micros()).unwrap_or(u64::MAX)
}
