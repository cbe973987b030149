/* STM32G474RE (e.g. NUCLEO-G474RE, moteus r4): 512 KiB flash, 128 KiB SRAM (SRAM1+SRAM2+CCM alias).
 * The last 16 KiB of flash (0x0807C000..0x08080000, eight 2 KiB pages in dual-bank mode) are the
 * record region: two 8 KiB slots of firmware::storage::RecordStore. The program never links there. */
MEMORY
{
  FLASH  : ORIGIN = 0x08000000, LENGTH = 512K - 16K
  RECORD : ORIGIN = 0x0807C000, LENGTH = 16K
  RAM    : ORIGIN = 0x20000000, LENGTH = 96K
}

_record_start = ORIGIN(RECORD);
_record_end = ORIGIN(RECORD) + LENGTH(RECORD);
