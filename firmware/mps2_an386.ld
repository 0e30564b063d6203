/* The MPS2 AN386 board (a Cortex-M4F) as QEMU models it: code in the SSRAM at 0, data
 * in the SSRAM at 0x20000000.  The regions are the sizes the firmware's budget allows
 * (docs/results.md), so a build that outgrows them fails at link time. */
MEMORY
{
    FLASH (rx) : ORIGIN = 0x00000000, LENGTH = 32K
    RAM (rwx)  : ORIGIN = 0x20000000, LENGTH = 8K
}

ENTRY(reset_handler)

SECTIONS
{
    .text : {
        KEEP(*(.vectors))
        *(.text*)
        *(.rodata*)
        . = ALIGN(4);
    } > FLASH

    .ARM.exidx : { *(.ARM.exidx*) } > FLASH

    __data_load = LOADADDR(.data);
    .data : {
        __data_start = .;
        *(.data*)
        . = ALIGN(4);
        __data_end = .;
    } > RAM AT > FLASH

    .bss (NOLOAD) : {
        __bss_start = .;
        *(.bss*)
        *(COMMON)
        . = ALIGN(4);
        __bss_end = .;
    } > RAM

    /* the stack: what RAM has left, growing down from its end */
    __stack_limit = __bss_end;
    __stack_top = ORIGIN(RAM) + LENGTH(RAM);
}
