"""The controller of one follower as firmware for a Cortex-M4F (``firmware/``): its build
with the ARM toolchain, its frames, the emulated board it runs on (QEMU's ``mps2-an386``)
and what it costs (flash, RAM, instructions a step).  ``smdob firmware build|report`` and
``smdob run --pil I`` use it."""
