//! The command gate: per bus cycle, decides whether the controller's command is applied, the
//! previous torque held, or the arm safe-stopped. Sans-IO (no clock, no ports): the bus-cycle
//! loop feeds it what arrived and when, so every transition is unit-tested.
//!
//! Rules (cycle k, the command must answer state k−1 and be sent by that state's
//! `reply_by_mono_ns`, the nominal start of cycle k):
//! * fresh command while running → apply its torque, miss counter reset;
//! * absent, stale (answers another state) or late → a miss: hold the last applied torque;
//!   the `max_missed`-th consecutive miss → [`ArmState::SafeStop`] (zero torque + brake);
//! * an enable request in `Ready` or `SafeStop` → `Running` from the next cycle (this cycle stays
//!   braked, so the controller's first command answers a state it saw as running).

use super::payload::{ArmEvent, ArmState, MODE_TORQUE, TorqueCommand};

/// What the arm side does this cycle.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Actuation {
    /// Apply the command's torque.
    Apply,
    /// Keep the last applied torque (a miss below the limit).
    Hold,
    /// Zero torque and brake (not enabled, or safe stop).
    Brake,
}

/// Why a cycle counted as a miss.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Miss {
    /// No new command arrived.
    Absent,
    /// The command answered another state.
    Stale,
    /// The command was sent after its deadline.
    Late,
}

/// Result of one cycle.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct GateOutput {
    /// What to do with the arm.
    pub actuation: Actuation,
    /// The miss of this cycle, if any (only while running).
    pub miss: Option<Miss>,
    /// A state change this cycle.
    pub event: Option<ArmEvent>,
}

/// The gate's state.
#[derive(Clone, Debug)]
pub struct CommandGate {
    max_missed: u32,
    state: ArmState,
    missed: u32,
    /// At least one command was applied since the last enable (else "hold" has nothing to hold).
    applied_since_enable: bool,
    missed_total: u64,
    safe_stops: u64,
}

impl CommandGate {
    /// A gate in `Ready` that safe-stops at the `max_missed`-th consecutive miss (≥ 1).
    pub fn new(max_missed: u32) -> CommandGate {
        CommandGate {
            max_missed: max_missed.max(1),
            state: ArmState::Ready,
            missed: 0,
            applied_since_enable: false,
            missed_total: 0,
            safe_stops: 0,
        }
    }

    /// Current state.
    pub fn state(&self) -> ArmState {
        self.state
    }

    /// Misses while running, total.
    pub fn missed_total(&self) -> u64 {
        self.missed_total
    }

    /// Safe stops so far.
    pub fn safe_stops(&self) -> u64 {
        self.safe_stops
    }

    /// Consecutive misses now.
    pub fn consecutive_missed(&self) -> u32 {
        self.missed
    }

    /// Safe stop now (a dead controller node): counts as a safe stop, resumes only on enable.
    pub fn force_safe_stop(&mut self) {
        if self.state == ArmState::Running {
            self.state = ArmState::SafeStop;
            self.safe_stops += 1;
        }
    }

    /// Forces a state (the bus loop uses it for `Fault`).
    pub fn set_state(&mut self, s: ArmState) {
        self.state = s;
    }

    /// One cycle. `expected_seq` = seq of the previous state (the one the command must answer),
    /// `None` before the first state; `reply_by_ns` = that state's deadline (`CLOCK_MONOTONIC`);
    /// `command` = the command received this cycle, if any; `enable` = an enable request arrived.
    pub fn cycle(
        &mut self,
        expected_seq: Option<u64>,
        reply_by_ns: u64,
        command: Option<&TorqueCommand>,
        enable: bool,
    ) -> GateOutput {
        match self.state {
            ArmState::Ready | ArmState::SafeStop if enable => {
                self.state = ArmState::Running;
                self.missed = 0;
                self.applied_since_enable = false;
                GateOutput {
                    actuation: Actuation::Brake,
                    miss: None,
                    event: Some(ArmEvent::Enabled),
                }
            }
            ArmState::Running => {
                let miss = match (command, expected_seq) {
                    (None, _) | (_, None) => Some(Miss::Absent),
                    (Some(c), Some(k)) if c.answers_seq != k => Some(Miss::Stale),
                    (Some(c), _) if c.mode != MODE_TORQUE => Some(Miss::Absent),
                    (Some(c), _) if c.sent_mono_ns > reply_by_ns => Some(Miss::Late),
                    _ => None,
                };
                match miss {
                    None => {
                        self.missed = 0;
                        self.applied_since_enable = true;
                        GateOutput {
                            actuation: Actuation::Apply,
                            miss: None,
                            event: None,
                        }
                    }
                    Some(m) => {
                        self.missed += 1;
                        self.missed_total += 1;
                        if self.missed >= self.max_missed {
                            self.state = ArmState::SafeStop;
                            self.safe_stops += 1;
                            GateOutput {
                                actuation: Actuation::Brake,
                                miss: Some(m),
                                event: Some(match m {
                                    Miss::Absent => ArmEvent::SafeStopAbsent,
                                    Miss::Stale => ArmEvent::SafeStopStale,
                                    Miss::Late => ArmEvent::SafeStopLate,
                                }),
                            }
                        } else {
                            GateOutput {
                                actuation: if self.applied_since_enable {
                                    Actuation::Hold
                                } else {
                                    Actuation::Brake
                                },
                                miss: Some(m),
                                event: None,
                            }
                        }
                    }
                }
            }
            _ => GateOutput {
                actuation: Actuation::Brake,
                miss: None,
                event: None,
            },
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cmd(answers: u64, sent: u64) -> TorqueCommand {
        TorqueCommand {
            answers_seq: answers,
            sent_mono_ns: sent,
            mode: MODE_TORQUE,
            ..TorqueCommand::ZERO
        }
    }

    #[test]
    fn braked_until_enabled_then_applies() {
        let mut g = CommandGate::new(3);
        let c = cmd(0, 10);
        assert_eq!(
            g.cycle(Some(0), 100, Some(&c), false).actuation,
            Actuation::Brake
        );
        assert_eq!(g.state(), ArmState::Ready);
        let o = g.cycle(Some(1), 100, None, true);
        assert_eq!(
            (o.actuation, o.event),
            (Actuation::Brake, Some(ArmEvent::Enabled))
        );
        assert_eq!(g.state(), ArmState::Running);
        let o = g.cycle(Some(2), 100, Some(&cmd(2, 50)), false);
        assert_eq!((o.actuation, o.miss), (Actuation::Apply, None));
    }

    #[test]
    fn safe_stop_on_the_nth_consecutive_miss_and_resume_only_on_enable() {
        let mut g = CommandGate::new(3);
        g.cycle(Some(0), 100, None, true);
        assert_eq!(
            g.cycle(Some(1), 100, Some(&cmd(1, 1)), false).actuation,
            Actuation::Apply
        );
        // Miss, miss, fresh: counter resets.
        assert_eq!(
            g.cycle(Some(2), 100, None, false).actuation,
            Actuation::Hold
        );
        assert_eq!(
            g.cycle(Some(3), 100, Some(&cmd(1, 1)), false).miss,
            Some(Miss::Stale)
        );
        assert_eq!(
            g.cycle(Some(4), 100, Some(&cmd(4, 1)), false).actuation,
            Actuation::Apply
        );
        // Three consecutive misses of mixed kinds → safe stop on the third.
        assert_eq!(
            g.cycle(Some(5), 100, Some(&cmd(5, 101)), false).miss,
            Some(Miss::Late)
        );
        assert_eq!(g.cycle(Some(6), 100, None, false).miss, Some(Miss::Absent));
        let o = g.cycle(Some(7), 100, Some(&cmd(3, 1)), false);
        assert_eq!(
            (o.actuation, o.miss, o.event),
            (
                Actuation::Brake,
                Some(Miss::Stale),
                Some(ArmEvent::SafeStopStale)
            )
        );
        assert_eq!(g.state(), ArmState::SafeStop);
        assert_eq!((g.missed_total(), g.safe_stops()), (5, 1));
        // Fresh commands do not resume by themselves.
        for k in 8..20 {
            assert_eq!(
                g.cycle(Some(k), 100, Some(&cmd(k, 1)), false).actuation,
                Actuation::Brake
            );
        }
        assert_eq!(g.state(), ArmState::SafeStop);
        assert_eq!(
            g.cycle(Some(20), 100, None, true).event,
            Some(ArmEvent::Enabled)
        );
        assert_eq!(
            g.cycle(Some(21), 100, Some(&cmd(21, 1)), false).actuation,
            Actuation::Apply
        );
    }

    #[test]
    fn idle_mode_counts_as_absent_and_nothing_to_hold_brakes() {
        let mut g = CommandGate::new(2);
        g.cycle(Some(0), 100, None, true);
        let idle = TorqueCommand {
            answers_seq: 1,
            ..TorqueCommand::ZERO
        };
        let o = g.cycle(Some(1), 100, Some(&idle), false);
        assert_eq!(
            (o.actuation, o.miss),
            (Actuation::Brake, Some(Miss::Absent))
        );
        let o = g.cycle(Some(2), 100, None, false);
        assert_eq!(o.event, Some(ArmEvent::SafeStopAbsent));
    }

    #[test]
    fn max_missed_one_stops_at_the_first_miss() {
        let mut g = CommandGate::new(1);
        g.cycle(Some(0), 100, None, true);
        assert_eq!(
            g.cycle(Some(1), 100, None, false).event,
            Some(ArmEvent::SafeStopAbsent)
        );
    }
}
