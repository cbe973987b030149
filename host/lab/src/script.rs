//! A simulated assembly with a script of physical changes (modules unplugged / plugged at given
//! virtual times), as a [`CanBus`] — how `modrob commission --watch --script` and the tests
//! exercise re-commissioning. Script syntax (`--script`): comma-separated `SECONDS:off:K` /
//! `SECONDS:on:K`, K = chain index from 0 (base), e.g. `0.5:off:8,1.0:on:8`.

use crate::sim_bus::SimBus;
use protocol::time::Instant;
use protocol::wire::CanFrame;
use sim::assembly::SimAssembly;

use modrob_canopen::bus::{BusError, CanBus};

/// A scripted physical change.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Action {
    /// Module k loses power (unplugged).
    PowerOff(usize),
    /// Module k gets power (plugged back; it boots without node-ID).
    PowerOn(usize),
}

/// One step: at `at` (virtual time), do `action`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Step {
    /// When.
    pub at: Instant,
    /// What.
    pub action: Action,
}

/// Parses the `--script` syntax (see the module docs); `modules` bounds K.
pub fn parse(s: &str, modules: usize) -> Result<Vec<Step>, String> {
    let mut out = Vec::new();
    for (i, item) in s
        .split(',')
        .map(str::trim)
        .filter(|x| !x.is_empty())
        .enumerate()
    {
        let bad = |why: &str| {
            format!(
                "--script item {} `{item}`: {why} (expected SECONDS:off|on:K)",
                i + 1
            )
        };
        let f: Vec<&str> = item.split(':').collect();
        let [t, what, k] = f[..] else {
            return Err(bad("three fields separated by ':'"));
        };
        let t: f64 = t.parse().map_err(|_| bad("SECONDS is not a number"))?;
        let Ok(at) =
            modrob_records::input::duration_from_secs(t, modrob_records::input::MAX_DURATION_S)
        else {
            return Err(bad(&format!(
                "SECONDS must be in [0, {}]",
                modrob_records::input::MAX_DURATION_S
            )));
        };
        let k: usize = k.parse().map_err(|_| bad("K is not a module index"))?;
        if k >= modules {
            return Err(bad(&format!(
                "K must be below {modules}, the number of modules"
            )));
        }
        let action = match what {
            "off" => Action::PowerOff(k),
            "on" => Action::PowerOn(k),
            _ => return Err(bad("the action must be `off` or `on`")),
        };
        out.push(Step {
            at: Instant::ZERO + at,
            action,
        });
    }
    out.sort_by_key(|s| s.at);
    Ok(out)
}

/// The assembly plus its script; steps run when virtual time reaches them.
pub struct ScriptedAssembly {
    /// The assembly.
    pub asm: SimAssembly,
    steps: Vec<Step>,
    next: usize,
}

impl ScriptedAssembly {
    /// Wraps `asm` with `steps` (sorted by time).
    pub fn new(asm: SimAssembly, mut steps: Vec<Step>) -> Self {
        steps.sort_by_key(|s| s.at);
        ScriptedAssembly {
            asm,
            steps,
            next: 0,
        }
    }

    fn apply_due(&mut self) {
        let now = self.asm.now();
        while let Some(s) = self.steps.get(self.next)
            && s.at <= now
        {
            match s.action {
                Action::PowerOff(k) => self.asm.set_power(k, false),
                Action::PowerOn(k) => self.asm.set_power(k, true),
            }
            self.next += 1;
        }
    }
}

impl CanBus for ScriptedAssembly {
    fn send(&mut self, frame: &CanFrame) -> Result<(), BusError> {
        self.apply_due();
        CanBus::send(&mut SimBus(&mut self.asm), frame)
    }

    fn recv(&mut self, deadline: Instant) -> Result<Option<CanFrame>, BusError> {
        loop {
            self.apply_due();
            let step = self.steps.get(self.next).map(|s| s.at);
            match step {
                Some(at) if at < deadline => {
                    if let Some(f) = CanBus::recv(&mut SimBus(&mut self.asm), at)? {
                        return Ok(Some(f));
                    }
                }
                _ => return CanBus::recv(&mut SimBus(&mut self.asm), deadline),
            }
        }
    }

    fn now(&self) -> Instant {
        self.asm.now()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn parses_and_sorts_steps() {
        let s = parse("1.0:on:8, 0.5:off:8", 9).unwrap();
        assert_eq!(
            s,
            vec![
                Step {
                    at: Instant::from_micros(500_000),
                    action: Action::PowerOff(8)
                },
                Step {
                    at: Instant::from_micros(1_000_000),
                    action: Action::PowerOn(8)
                },
            ]
        );
    }

    #[test]
    fn errors_name_the_item() {
        let e = parse("0.5:off:9", 9).unwrap_err();
        assert!(e.contains("item 1") && e.contains("below 9"), "{e}");
        let e = parse("0.5:off:1,x:on:1", 9).unwrap_err();
        assert!(e.contains("item 2") && e.contains("SECONDS"), "{e}");
        let e = parse("0.5:blink:1", 9).unwrap_err();
        assert!(e.contains("`off` or `on`"), "{e}");
    }
}
