/* The APPLICATION of the STM32G474RE board (e.g. NUCLEO-G474RE, moteus r4): 512 KiB flash, 128 KiB
 * SRAM (SRAM1+SRAM2+CCM). The application runs from the *active* firmware slot, after its 512-byte
 * image header (0x08008000 + 0x200): the bootloader (memory-bootloader.x) starts it there.
 * firmware::layout is the one definition of these addresses; firmware/tests/layout.rs checks that
 * every region below equals it.
 *   BOOT   0x08000000  32 KiB  bootloader (not linked here)
 *   FLASH  0x08008200  active slot's program (slot 152 KiB less the header page)
 *   DFU    0x0802E000  152 KiB download slot, BACKUP 0x08054000 152 KiB, STATE 0x0807A000 4 KiB
 *   RECORD 0x0807C000  16 KiB: two 8 KiB slots of firmware::storage::RecordStore
 * The program never links outside FLASH. */
MEMORY
{
  FLASH  : ORIGIN = 0x08008200, LENGTH = 152K - 0x200
  RECORD : ORIGIN = 0x0807C000, LENGTH = 16K
  RAM    : ORIGIN = 0x20000000, LENGTH = 96K
}

_record_start = ORIGIN(RECORD);
_record_end = ORIGIN(RECORD) + LENGTH(RECORD);
