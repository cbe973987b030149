/* QEMU mps2-an386 (Arm AN386, Cortex-M4F): ZBT SSRAM1, 4 MiB at 0x00000000, holds the code (QEMU
 * loads the ELF there), ZBT SSRAM2&3, 4 MiB at 0x20000000, is data and stack. This is the test
 * harness's map, not the STM32G474's (../memory.x): the cases keep whole 16 KiB flash models on
 * the stack, which the board never does. The board's figures are measured around the module's
 * own calls (src/probe.rs) and from the board ELF (scripts/firmware-size). */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 4M
  RAM   : ORIGIN = 0x20000000, LENGTH = 4M
}
