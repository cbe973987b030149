//! Peripherals for the cases, `no_std` and allocation-free so that they run on the target: a CAN
//! port over two frame queues, chain pins, a RAM NOR flash with power-cut injection, and joint
//! hardware (actuator, encoder) that the case reads back and moves.

use core::cell::{Cell, RefCell};

use embedded_storage::nor_flash::{
    ErrorType, NorFlash, NorFlashError, NorFlashErrorKind, ReadNorFlash,
};
use firmware::hal::{Actuator, Encoder};
use heapless::Deque;
use protocol::wire::CanFrame;

/// Both directions of a point-to-point bus between the case (master) and one module.
pub struct Bus {
    /// Frames to the module.
    pub to_module: Deque<CanFrame, 64>,
    /// Frames the module sent.
    pub from_module: Deque<CanFrame, 128>,
}

impl Bus {
    pub const fn new() -> Self {
        Bus {
            to_module: Deque::new(),
            from_module: Deque::new(),
        }
    }
}

/// The module's end of a [`Bus`].
pub struct Port<'a>(pub &'a RefCell<Bus>);

#[derive(Clone, Copy, Debug)]
pub struct PortError;

impl embedded_can::Error for PortError {
    fn kind(&self) -> embedded_can::ErrorKind {
        embedded_can::ErrorKind::Other
    }
}

impl embedded_can::nb::Can for Port<'_> {
    type Frame = CanFrame;
    type Error = PortError;
    fn transmit(&mut self, frame: &CanFrame) -> nb::Result<Option<CanFrame>, PortError> {
        self.0
            .borrow_mut()
            .from_module
            .push_back(*frame)
            .map_err(|_| nb::Error::WouldBlock)?;
        Ok(None)
    }
    fn receive(&mut self) -> nb::Result<CanFrame, PortError> {
        self.0
            .borrow_mut()
            .to_module
            .pop_front()
            .ok_or(nb::Error::WouldBlock)
    }
}

/// A chain-enable pin: input (the case drives it) or output (the case reads it).
pub struct Pin<'a>(pub &'a Cell<bool>);

impl embedded_hal::digital::ErrorType for Pin<'_> {
    type Error = core::convert::Infallible;
}
impl embedded_hal::digital::InputPin for Pin<'_> {
    fn is_high(&mut self) -> Result<bool, Self::Error> {
        Ok(self.0.get())
    }
    fn is_low(&mut self) -> Result<bool, Self::Error> {
        Ok(!self.0.get())
    }
}
impl embedded_hal::digital::OutputPin for Pin<'_> {
    fn set_low(&mut self) -> Result<(), Self::Error> {
        self.0.set(false);
        Ok(())
    }
    fn set_high(&mut self) -> Result<(), Self::Error> {
        self.0.set(true);
        Ok(())
    }
}

/// What the power stage was last told; `fail` makes every call fail.
#[derive(Default)]
pub struct Hw {
    pub current: Cell<f32>,
    pub brake: Cell<bool>,
    pub enabled: Cell<bool>,
    pub fail: Cell<bool>,
}

pub struct FakeActuator<'a>(pub &'a Hw);

impl Actuator for FakeActuator<'_> {
    type Error = &'static str;
    fn set_current(&mut self, amps: f32) -> Result<(), &'static str> {
        if self.0.fail.get() {
            return Err("gate driver");
        }
        self.0.current.set(amps);
        Ok(())
    }
    fn set_brake(&mut self, engaged: bool) -> Result<(), &'static str> {
        if self.0.fail.get() {
            return Err("gate driver");
        }
        self.0.brake.set(engaged);
        Ok(())
    }
    fn set_enabled(&mut self, enabled: bool) -> Result<(), &'static str> {
        if self.0.fail.get() {
            return Err("gate driver");
        }
        self.0.enabled.set(enabled);
        Ok(())
    }
}

/// Joint position (counts) and measured velocity (counts/s) that the case sets.
pub struct Shaft {
    pub counts: Cell<i32>,
    pub velocity: Cell<Option<f32>>,
}

impl Shaft {
    pub const fn new() -> Self {
        Shaft {
            counts: Cell::new(0),
            velocity: Cell::new(Some(0.0)),
        }
    }
}

pub struct FakeEncoder<'a> {
    pub shaft: &'a Shaft,
    pub cpr: u32,
}

impl Encoder for FakeEncoder<'_> {
    type Error = ();
    fn position_counts(&mut self) -> Result<i32, ()> {
        Ok(self.shaft.counts.get())
    }
    fn counts_per_rev(&self) -> u32 {
        self.cpr
    }
    fn velocity_counts_per_s(&mut self) -> Result<Option<f32>, ()> {
        Ok(self.shaft.velocity.get())
    }
}

/// What an interrupted flash operation leaves behind.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Cut {
    /// No trace.
    Clean,
    /// A seeded random part of it: some bits of the word cleared, some bytes of the sector erased.
    Garbage(u32),
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FlashError {
    NotAligned,
    OutOfBounds,
    PowerLoss,
}

impl NorFlashError for FlashError {
    fn kind(&self) -> NorFlashErrorKind {
        match self {
            FlashError::NotAligned => NorFlashErrorKind::NotAligned,
            FlashError::OutOfBounds => NorFlashErrorKind::OutOfBounds,
            FlashError::PowerLoss => NorFlashErrorKind::Other,
        }
    }
}

/// NOR flash in RAM with the STM32G4's geometry (8-byte words, 2 KiB pages): erase sets a page
/// to 0xFF, programming only clears bits. [`RamFlash::cut_after`] interrupts the operation after
/// `n` more (one word programmed or one page erased = one operation); from then on every access
/// fails until [`RamFlash::power_on`]. The same model as `sim::flash::SimFlash`, small and
/// `no_std` so that it runs on the target.
#[derive(Clone)]
pub struct RamFlash<const N: usize> {
    mem: [u8; N],
    ops: u32,
    budget: Option<u32>,
    cut: Cut,
    rng: u32,
    dead: bool,
}

impl<const N: usize> RamFlash<N> {
    pub const WORD: usize = 8;
    pub const PAGE: usize = 2048;

    pub fn new() -> Self {
        RamFlash {
            mem: [0xFF; N],
            ops: 0,
            budget: None,
            cut: Cut::Clean,
            rng: 1,
            dead: false,
        }
    }
    pub fn bytes_mut(&mut self) -> &mut [u8] {
        &mut self.mem
    }
    pub fn ops(&self) -> u32 {
        self.ops
    }
    pub fn cut_after(&mut self, n: u32, cut: Cut) {
        self.budget = Some(n);
        self.cut = cut;
        if let Cut::Garbage(seed) = cut {
            self.rng = seed | 1;
        }
    }
    pub fn power_on(&mut self) {
        self.dead = false;
        self.budget = None;
    }
    /// xorshift32: the garbage pattern, seeded per cut.
    fn next(&mut self) -> u32 {
        let mut x = self.rng;
        x ^= x << 13;
        x ^= x >> 17;
        x ^= x << 5;
        self.rng = x;
        x
    }
    fn step(&mut self) -> bool {
        match &mut self.budget {
            Some(0) => {
                self.dead = true;
                self.budget = None;
                false
            }
            Some(n) => {
                *n -= 1;
                self.ops += 1;
                true
            }
            None => {
                self.ops += 1;
                true
            }
        }
    }
    fn check(&self, offset: u32, len: usize, align: usize) -> Result<(), FlashError> {
        if self.dead {
            return Err(FlashError::PowerLoss);
        }
        let o = offset as usize;
        if !o.is_multiple_of(align) || !len.is_multiple_of(align) {
            return Err(FlashError::NotAligned);
        }
        if o.checked_add(len).is_none_or(|end| end > N) {
            return Err(FlashError::OutOfBounds);
        }
        Ok(())
    }
}

impl<const N: usize> ErrorType for RamFlash<N> {
    type Error = FlashError;
}

impl<const N: usize> ReadNorFlash for RamFlash<N> {
    const READ_SIZE: usize = 1;
    fn read(&mut self, offset: u32, bytes: &mut [u8]) -> Result<(), FlashError> {
        self.check(offset, bytes.len(), 1)?;
        let o = offset as usize;
        bytes.copy_from_slice(&self.mem[o..o + bytes.len()]);
        Ok(())
    }
    fn capacity(&self) -> usize {
        N
    }
}

impl<const N: usize> NorFlash for RamFlash<N> {
    const WRITE_SIZE: usize = Self::WORD;
    const ERASE_SIZE: usize = Self::PAGE;
    fn erase(&mut self, from: u32, to: u32) -> Result<(), FlashError> {
        if to < from {
            return Err(FlashError::OutOfBounds);
        }
        self.check(from, (to - from) as usize, Self::PAGE)?;
        for page in (from as usize / Self::PAGE)..(to as usize / Self::PAGE) {
            let range = page * Self::PAGE..(page + 1) * Self::PAGE;
            if !self.step() {
                if let Cut::Garbage(_) = self.cut {
                    for i in range {
                        match self.next() % 3 {
                            0 => self.mem[i] = 0xFF,
                            1 => {}
                            _ => self.mem[i] |= self.next() as u8,
                        }
                    }
                }
                return Err(FlashError::PowerLoss);
            }
            self.mem[range].fill(0xFF);
        }
        Ok(())
    }
    fn write(&mut self, offset: u32, bytes: &[u8]) -> Result<(), FlashError> {
        self.check(offset, bytes.len(), Self::WORD)?;
        let base = offset as usize;
        for (w, word) in bytes.chunks(Self::WORD).enumerate() {
            let at = base + w * Self::WORD;
            if !self.step() {
                if let Cut::Garbage(_) = self.cut {
                    for (i, &b) in word.iter().enumerate() {
                        let mask = self.next() as u8;
                        self.mem[at + i] &= b | mask;
                    }
                }
                return Err(FlashError::PowerLoss);
            }
            for (i, &b) in word.iter().enumerate() {
                self.mem[at + i] &= b;
            }
        }
        Ok(())
    }
}

/// A handle to a [`RamFlash`] that the case keeps: the module holds a pointer-sized handle, as on
/// the board (embassy's `Flash` is a handle to the controller), so its size and stack figures
/// are the board's and not inflated by the 16 KiB model.
pub struct FlashRef<'a, const N: usize>(pub &'a RefCell<RamFlash<N>>);

impl<const N: usize> ErrorType for FlashRef<'_, N> {
    type Error = FlashError;
}

impl<const N: usize> ReadNorFlash for FlashRef<'_, N> {
    const READ_SIZE: usize = 1;
    fn read(&mut self, offset: u32, bytes: &mut [u8]) -> Result<(), FlashError> {
        self.0.borrow_mut().read(offset, bytes)
    }
    fn capacity(&self) -> usize {
        N
    }
}

impl<const N: usize> NorFlash for FlashRef<'_, N> {
    const WRITE_SIZE: usize = RamFlash::<N>::WORD;
    const ERASE_SIZE: usize = RamFlash::<N>::PAGE;
    fn erase(&mut self, from: u32, to: u32) -> Result<(), FlashError> {
        self.0.borrow_mut().erase(from, to)
    }
    fn write(&mut self, offset: u32, bytes: &[u8]) -> Result<(), FlashError> {
        self.0.borrow_mut().write(offset, bytes)
    }
}
