// UART0 (the USB serial port) at 1,000,000 baud with interrupt-driven ring buffers (512 B
// in, 256 bytes out): the receive interrupt only buffers (and arms the e-stop watch on
// Timer3's compare), where the Arduino core's Serial took ~270 cycles per byte written.
#pragma once

#include <stddef.h>
#include <stdint.h>

namespace board {

void uart_begin();
// Queue `n` bytes for sending if all of them fit (never waits); false if they do not.
bool uart_write(const uint8_t* data, size_t n);
// The next received byte into `byte`; false if none is waiting.
bool uart_read(uint8_t& byte);
// An ESTOP frame the receive interrupt saw (and halted the steppers for) that the loop has
// not taken yet; uart_take_estop() takes it (true once per such frame).
bool uart_estop_pending();
bool uart_take_estop();
// A received byte or an e-stop the loop has not taken yet (call with interrupts off).
bool uart_work_waiting();

// What the receiver lost since power-up (each wraps at 2^16): bytes overrun in the UART
// (DOR0: the receive interrupt came more than two bytes late), bytes with a framing error
// (FE0), and bytes the receive ring had no room for.
struct UartLosses {
    uint16_t overruns, framing, dropped;
};
UartLosses uart_losses();

}  // namespace board
