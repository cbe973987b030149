//! The CiA 402 side of the module's drive ([`firmware::drive::Cia402`]): the switch-on gate, the
//! fault reset that waits for the host heartbeat, the accepted modes. States by CiA 402 figure 8:
//! shutdown 0x06 → ready to switch on, 0x0F → switched on + operation enabled, fault reset =
//! rising edge of bit 7 (0x80).

use firmware::drive::{Cia402, SwitchOnRefused};
use protocol::cia402::{DriveState, ModeOfOperation};

#[test]
fn switch_on_is_refused_while_torque_is_not_allowed_and_nothing_changes() {
    let mut c = Cia402::new();
    assert_eq!(c.state(), DriveState::SwitchOnDisabled);
    assert_eq!(c.controlword(), 0);
    // Shutdown is not a switch-on: accepted even without torque.
    assert_eq!(c.handle_controlword(0x06, false, false), Ok(()));
    assert_eq!(c.state(), DriveState::ReadyToSwitchOn);
    assert_eq!(
        c.handle_controlword(0x0F, false, false),
        Err(SwitchOnRefused)
    );
    assert_eq!(
        c.handle_controlword(0x07, false, false),
        Err(SwitchOnRefused)
    );
    assert_eq!(c.state(), DriveState::ReadyToSwitchOn);
    assert_eq!(c.controlword(), 0x06, "a refused controlword is not kept");
    assert!(!c.power_enabled());
    // Allowed: enable operation.
    assert_eq!(c.handle_controlword(0x0F, true, false), Ok(()));
    assert_eq!(c.state(), DriveState::OperationEnabled);
    assert_eq!(c.controlword(), 0x0F);
    assert!(c.power_enabled() && c.follows_setpoint());
}

#[test]
fn a_fault_resets_only_once_the_host_heartbeat_is_back() {
    let mut c = Cia402::new();
    c.handle_controlword(0x06, true, false).unwrap();
    c.handle_controlword(0x0F, true, false).unwrap();
    c.fault();
    assert_eq!(c.state(), DriveState::Fault);
    assert!(!c.power_enabled());
    // Host lost: the fault condition stays, the reset edge does nothing.
    c.handle_controlword(0x00, true, true).unwrap();
    c.handle_controlword(0x80, true, true).unwrap();
    assert_eq!(c.state(), DriveState::Fault);
    // Host back: a new rising edge resets (transition 15).
    c.handle_controlword(0x00, true, false).unwrap();
    c.handle_controlword(0x80, true, false).unwrap();
    assert_eq!(c.state(), DriveState::SwitchOnDisabled);
}

#[test]
fn only_cyclic_synchronous_torque_or_no_mode_is_accepted() {
    let mut c = Cia402::new();
    assert_eq!(
        c.set_mode(ModeOfOperation::ProfilePosition),
        Err(ModeOfOperation::ProfilePosition)
    );
    assert_eq!(c.mode(), ModeOfOperation::None);
    assert_eq!(c.set_mode(ModeOfOperation::CyclicSyncTorque), Ok(()));
    assert_eq!(c.mode(), ModeOfOperation::CyclicSyncTorque);
    c.handle_controlword(0x06, true, false).unwrap();
    c.handle_controlword(0x0F, true, false).unwrap();
    // Operation enabled 0x27, voltage enabled bit 4, remote bit 9, CSx "follows target" bit 12;
    // warning bit 7 as asked.
    assert_eq!(c.statusword(false), 0x27 | 1 << 4 | 1 << 9 | 1 << 12);
    assert_eq!(
        c.statusword(true),
        0x27 | 1 << 4 | 1 << 7 | 1 << 9 | 1 << 12
    );
    assert_eq!(c.set_mode(ModeOfOperation::None), Ok(()));
}
