/* MPS2 AN386 under QEMU maps 4 MiB at each origin; link against a real Cortex-M4F part's budget
   (1 MiB flash, 128 KiB RAM, e.g. STM32F405/nRF52840-class) so the linker enforces it. */
MEMORY
{
  FLASH : ORIGIN = 0x00000000, LENGTH = 1024K
  RAM   : ORIGIN = 0x20000000, LENGTH = 128K
}
