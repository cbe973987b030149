//! Peripheral traits the module application is written against (embassy style: the application
//! sees only traits; the board binary and the simulator provide the implementations).
//!
//! * CAN controller: [`CanPort`] = `embedded_can::nb::Can<Frame = CanFrame>` (non-blocking: an empty
//!   RX FIFO answers `nb::Error::WouldBlock`, never blocks the main loop).
//! * Daisy-chain enable input and output: [`InputPin`] / [`OutputPin`] of embedded-hal 1.x.
//! * Record storage: [`NorFlash`] of embedded-storage (see [`crate::storage::RecordStore`]).
//! * Joint modules: [`Actuator`] (motor current, brake, power stage) and [`Encoder`] (joint position).
//! * Time is not a trait: the caller passes the current [`protocol::time::Instant`] to every poll.

pub use embedded_hal::digital::{InputPin, OutputPin};
pub use embedded_storage::nor_flash::{NorFlash, ReadNorFlash};
use protocol::wire::CanFrame;

/// A CAN controller carrying classic frames, polled without blocking.
///
/// Blanket-implemented for every `embedded_can::nb::Can<Frame = CanFrame>`.
pub trait CanPort: embedded_can::nb::Can<Frame = CanFrame> {}
impl<T: embedded_can::nb::Can<Frame = CanFrame>> CanPort for T {}

/// The power stage of a joint module: current-controlled motor, holding brake, enable.
///
/// The current loop itself runs in the drive hardware (or the plant); this trait only sets its
/// reference. Implementations must not block.
pub trait Actuator {
    /// Hardware error (e.g. gate-driver fault, over-temperature).
    type Error: core::fmt::Debug;

    /// Sets the motor current reference, A (motor side; positive produces positive joint torque
    /// through `τ = k_τ k_r i`).
    fn set_current(&mut self, amps: f32) -> Result<(), Self::Error>;

    /// Engages (`true`) or releases (`false`) the holding brake. An engaged brake holds the joint.
    fn set_brake(&mut self, engaged: bool) -> Result<(), Self::Error>;

    /// Enables (`true`) or disables (`false`) the power stage. A disabled stage produces no torque.
    fn set_enabled(&mut self, enabled: bool) -> Result<(), Self::Error>;
}

/// The joint position sensor of a joint module.
///
/// Counts measure the joint (output) shaft: a motor-side encoder reports `counts_per_rev` per joint
/// revolution, i.e. its own resolution times the gear ratio. Zero is the joint's raw zero (`q = 0`,
/// before the record's offset δ^J is added by the kinematic model).
pub trait Encoder {
    /// Sensor error (e.g. lost absolute-encoder link).
    type Error: core::fmt::Debug;

    /// Position, counts (multi-turn, signed).
    fn position_counts(&mut self) -> Result<i32, Self::Error>;

    /// Counts per joint revolution (revolute) or per metre (prismatic); > 0.
    fn counts_per_rev(&self) -> u32;

    /// Velocity, counts/s, if the drive measures it; `None` otherwise.
    fn velocity_counts_per_s(&mut self) -> Result<Option<f32>, Self::Error>;
}
