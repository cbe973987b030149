//! Daisy-chain enable lines between simulated modules.
//!
//! A line is one wire: the driving module's [`ChainOutput`] and the next module's [`ChainInput`]
//! share its level (`Rc<Cell<…>>`, single-threaded simulation). A line can be given a stuck-at
//! fault: the input then reads the stuck level whatever the output drives. An undriven line reads
//! low (the enable input has a pull-down), so a chain is enabled module by module, in order.

use std::cell::Cell;
use std::convert::Infallible;
use std::rc::Rc;

use embedded_hal::digital::{ErrorType, InputPin, OutputPin, StatefulOutputPin};

/// A stuck-at fault on a chain line.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Stuck {
    /// Reads low whatever is driven (e.g. a broken wire with the pull-down).
    Low,
    /// Reads high whatever is driven (e.g. a short to the supply).
    High,
}

#[derive(Debug, Default)]
struct Wire {
    driven: Cell<bool>,
    stuck: Cell<Option<Stuck>>,
}

impl Wire {
    fn level(&self) -> bool {
        match self.stuck.get() {
            Some(Stuck::Low) => false,
            Some(Stuck::High) => true,
            None => self.driven.get(),
        }
    }
}

/// A handle on one chain line, for fault injection and observation.
#[derive(Clone, Debug)]
pub struct ChainLine(Rc<Wire>);

impl ChainLine {
    /// Sets (`Some`) or clears (`None`) a stuck-at fault.
    pub fn set_stuck(&self, stuck: Option<Stuck>) {
        self.0.stuck.set(stuck);
    }

    /// The current stuck-at fault.
    pub fn stuck(&self) -> Option<Stuck> {
        self.0.stuck.get()
    }

    /// The level the input reads (driven level, overridden by a fault).
    pub fn level(&self) -> bool {
        self.0.level()
    }

    /// The level the output drives (before any fault).
    pub fn driven(&self) -> bool {
        self.0.driven.get()
    }
}

/// The driving end of a chain line (a module's enable output, or the host's chain start).
#[derive(Debug)]
pub struct ChainOutput(Rc<Wire>);

/// The receiving end of a chain line (the next module's enable input).
#[derive(Debug)]
pub struct ChainInput(Rc<Wire>);

/// One undriven (low) line: its output end, input end and a handle for faults.
pub fn chain_line() -> (ChainOutput, ChainInput, ChainLine) {
    let w = Rc::new(Wire::default());
    (ChainOutput(w.clone()), ChainInput(w.clone()), ChainLine(w))
}

/// The chain enable pins of one module.
#[derive(Debug)]
pub struct ModulePins {
    /// Enable input, wired to the previous module's output (or the chain start).
    pub input: ChainInput,
    /// Enable output, wired to the next module's input (or the chain end).
    pub output: ChainOutput,
}

/// A daisy chain of `n` modules in physical order.
#[derive(Debug)]
pub struct DaisyChain {
    /// Drives the first module's input (the host, or a jumper held high).
    pub start: ChainOutput,
    /// Pins of module 0..n, in chain order.
    pub modules: Vec<ModulePins>,
    /// Reads the last module's output.
    pub end: ChainInput,
    /// The n + 1 lines: line `i` feeds module `i`; line `n` leaves the last module.
    pub lines: Vec<ChainLine>,
}

/// Wires `n` modules: start → module 0 → module 1 → … → module n−1 → end.
pub fn daisy_chain(n: usize) -> DaisyChain {
    let (start, mut next_in, first) = chain_line();
    let mut lines = vec![first];
    let mut modules = Vec::with_capacity(n);
    for _ in 0..n {
        let (out, inp, line) = chain_line();
        modules.push(ModulePins {
            input: next_in,
            output: out,
        });
        next_in = inp;
        lines.push(line);
    }
    DaisyChain {
        start,
        modules,
        end: next_in,
        lines,
    }
}

impl ErrorType for ChainOutput {
    type Error = Infallible;
}

impl OutputPin for ChainOutput {
    fn set_low(&mut self) -> Result<(), Infallible> {
        self.0.driven.set(false);
        Ok(())
    }

    fn set_high(&mut self) -> Result<(), Infallible> {
        self.0.driven.set(true);
        Ok(())
    }
}

impl StatefulOutputPin for ChainOutput {
    fn is_set_high(&mut self) -> Result<bool, Infallible> {
        Ok(self.0.driven.get())
    }

    fn is_set_low(&mut self) -> Result<bool, Infallible> {
        Ok(!self.0.driven.get())
    }
}

impl ErrorType for ChainInput {
    type Error = Infallible;
}

impl InputPin for ChainInput {
    fn is_high(&mut self) -> Result<bool, Infallible> {
        Ok(self.0.level())
    }

    fn is_low(&mut self) -> Result<bool, Infallible> {
        Ok(!self.0.level())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn output_drives_next_input_only() {
        let mut c = daisy_chain(3);
        assert!(c.modules[0].input.is_low().unwrap());
        c.start.set_high().unwrap();
        assert!(c.modules[0].input.is_high().unwrap());
        assert!(c.modules[1].input.is_low().unwrap());
        c.modules[0].output.set_high().unwrap();
        assert!(c.modules[1].input.is_high().unwrap());
        assert!(c.modules[2].input.is_low().unwrap());
        c.modules[2].output.set_high().unwrap();
        assert!(c.end.is_high().unwrap());
        assert_eq!(c.lines.len(), 4);
    }

    #[test]
    fn stuck_faults_override_the_driver() {
        let mut c = daisy_chain(2);
        c.modules[0].output.set_high().unwrap();
        c.lines[1].set_stuck(Some(Stuck::Low));
        assert!(c.modules[1].input.is_low().unwrap());
        assert!(c.lines[1].driven());
        c.lines[1].set_stuck(Some(Stuck::High));
        c.modules[0].output.set_low().unwrap();
        assert!(c.modules[1].input.is_high().unwrap());
        c.lines[1].set_stuck(None);
        assert!(c.modules[1].input.is_low().unwrap());
    }
}
