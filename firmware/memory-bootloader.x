/* The BOOTLOADER of the STM32G474RE board (src/bin/bootloader.rs): the first 32 KiB of flash, the
 * reset vector table the MCU boots from. It runs firmware::update::boot over the update slots and
 * starts the application in the active slot (0x08008200, memory.x). firmware::layout is the one
 * definition of these addresses; firmware/tests/layout.rs checks this file against it. */
MEMORY
{
  FLASH  : ORIGIN = 0x08000000, LENGTH = 32K
  RAM    : ORIGIN = 0x20000000, LENGTH = 96K
}
