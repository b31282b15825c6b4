/* Interrupt handler names for cortex-m-rt's `device` feature (which INCLUDEs this file). The
   example enables no interrupt: every entry of its `__INTERRUPTS` (src/main.rs) is cortex-m-rt's
   DefaultHandler, so no names are needed here. */
