/* Reset and fault vectors of the Cortex-M4F firmware: copy .data, zero .bss, paint the
 * stack (so that its deepest use can be read back), turn the FPU on, run main. */
#include <stdint.h>

#include "firmware.h"

extern uint32_t __data_load, __data_start, __data_end, __bss_start, __bss_end, __stack_limit, __stack_top;
int main(void);
void reset_handler(void);

static void fault_handler(void)
{
    firmware_fault(); /* an error frame, then stop: the host sees the fault and the process exits */
}

__attribute__((section(".vectors"), used)) static void (*const vectors[16])(void) = {
    (void (*)(void))(&__stack_top), reset_handler, fault_handler, fault_handler, fault_handler, fault_handler,
    fault_handler, 0, 0, 0, 0, fault_handler, fault_handler, 0, fault_handler, fault_handler,
};


__attribute__((naked, noreturn)) void reset_handler(void)
{
    /* naked: nothing of this function lives on the stack it paints */
    __asm volatile(
        "ldr r0, =__data_load\n ldr r1, =__data_start\n ldr r2, =__data_end\n"
        "1: cmp r1, r2\n bhs 2f\n ldr r3, [r0], #4\n str r3, [r1], #4\n b 1b\n"
        "2: ldr r1, =__bss_start\n ldr r2, =__bss_end\n movs r3, #0\n"
        "3: cmp r1, r2\n bhs 4f\n str r3, [r1], #4\n b 3b\n"
        "4: ldr r2, =__stack_top\n ldr r3, =0x5AC3A55C\n"
        "5: cmp r1, r2\n bhs 6f\n str r3, [r1], #4\n b 5b\n"
        "6: ldr r0, =0xE000ED88\n ldr r1, [r0]\n orr r1, r1, #0xF00000\n str r1, [r0]\n dsb\n isb\n"
        "bl main\n"
        "7: b 7b\n");
}

uint32_t firmware_stack_used(void)
{
    const uint32_t *p = &__stack_limit;
    while (p < &__stack_top && *p == STACK_PAINT) p++;
    return (uint32_t)((uintptr_t)&__stack_top - (uintptr_t)p);
}
