/* STM32F405RG: 1 MiB flash, 128 KiB SRAM (SRAM1 + SRAM2, contiguous), 64 KiB CCM (unused).
   Flash sector 11 (128 KiB at 0x080E0000) is kept out of the image: its first word is the
   board's configuration word (address, mode, baud; joint-fw/src/settings.rs), written once per
   board, so one image serves every joint. */
MEMORY
{
  FLASH  : ORIGIN = 0x08000000, LENGTH = 896K
  CONFIG : ORIGIN = 0x080E0000, LENGTH = 128K
  RAM    : ORIGIN = 0x20000000, LENGTH = 128K
}
