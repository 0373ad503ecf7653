/* STM32F405RG: 1 MiB flash, 128 KiB SRAM (SRAM1 + SRAM2, contiguous), 64 KiB CCM (unused).
   Flash sector 11 (128 KiB at 0x080E0000) is kept out of the image: its first word is the
   board's configuration word (address, mode, baud; joint-fw/src/settings.rs), written once per
   board, so one image serves every joint.
   The last 32 bytes of SRAM are the reset record (src/safety.rs): outside every output
   section, so neither the start-up code (which zeroes .bss) nor a loader touches them, and
   SRAM keeps them across a system reset. The stack starts below them. */
MEMORY
{
  FLASH  : ORIGIN = 0x08000000, LENGTH = 896K
  CONFIG : ORIGIN = 0x080E0000, LENGTH = 128K
  RAM    : ORIGIN = 0x20000000, LENGTH = 128K - 32
  RESET_RECORD : ORIGIN = 0x20000000 + 128K - 32, LENGTH = 32
}

_reset_record = ORIGIN(RESET_RECORD);
