/* pil_port.h -- the porting layer of the PIL firmware (docs/pil.md): everything pil_main.c needs from the
 * hardware.  One implementation per board family (pil_port_mps2.c: QEMU's mps2 machines); to run the PIL
 * protocol on another board, implement these five functions for its UART and cycle counter.
 */
#ifndef PIL_PORT_H
#define PIL_PORT_H

#include <stddef.h>
#include <stdint.h>

/* Configure the UART (8N1; the baud rate is the port's choice) with transmit and receive enabled. */
void uart_init(void);

/* Send n bytes (blocking until the last one is accepted by the transmitter). */
void uart_write(const uint8_t *p, size_t n);

/* Receive one byte, blocking until it arrives. */
uint8_t uart_read_byte(void);

/* Start the free-running step counter (SysTick on the mps2 port); may calibrate it. */
void cycle_counter_start(void);

/* The counter's ticks (monotonic, wraps modulo 2^32). */
uint32_t cycle_counter_read(void);

/* Instructions (or cycles, on a port whose counter counts cycles) per tick x SG_PIL_IPT_SCALE, measured by
 * cycle_counter_start; 0 if unknown. */
uint32_t cycle_counter_ipt_milli(void);

/* The core's CPUID register (0 if the port cannot read it). */
uint32_t port_cpuid(void);

/* Stack high-water mark: bytes of the stack ever used since reset (the stack is painted at reset). */
uint32_t port_stack_high_water(void);

/* Bytes of stack the firmware reserves. */
uint32_t port_stack_size(void);

#endif /* PIL_PORT_H */
