#include "uart.h"

#include <avr/interrupt.h>
#include <avr/io.h>
#include <string.h>

#include "../core/framing.h"
#include "../core/messages.h"
#include "pins.h"
#include "stepper.h"

namespace board {

namespace {

constexpr uint32_t kBaud = 1000000;
// U2X: 8 samples per bit, so 16 MHz / (8 x 1,000,000) - 1 = 1 is exact (0 % error)
constexpr uint16_t kUbrr = F_CPU / (8 * kBaud) - 1;

// the transmit ring: 256 bytes indexed by a byte (the index wraps by itself); the receive
// ring: 512 bytes, 5 ms of the line, over three times the longest control period
constexpr uint16_t kRx = 512;
volatile uint8_t rx_[kRx], tx_[256];
volatile uint16_t rx_head_ = 0, rx_tail_ = 0;
volatile uint8_t tx_head_ = 0, tx_tail_ = 0;

// The e-stop watch. The receive interrupt only buffers: into the ring, and (whether the
// ring has room or not: an e-stop in a flood still counts) the bytes since the last
// delimiter while there are at most 7. A delimiter that closes a run of exactly 7 (an ESTOP
// frame: COBS of type, seq, length 0 and CRC, 6 bytes; a RESET's too) hands them to the
// watch and arms Timer3's compare to run it a few cycles on, with interrupts on (the next
// byte is never held up); for a CRC-valid ESTOP it halts the steppers there and then, ahead
// of the main loop, which may be a whole control period (~1.7 ms) away from reading it. The
// loop still decodes the same frame, latches ESTOP and acknowledges it. (The receive
// interrupt decoded them itself before: its calls made it save 18 registers for every byte,
// and a flood at the line's rate spent ~68 % of the chip in it, leaving the main loop passes
// of 22-32 ms.) A watch takes ~30 us; the next run of 7 closes 80 us on at the earliest.
constexpr uint8_t kEstopEncoded = 7;
// the bytes since the last delimiter: the interrupt fills one buffer while the watch checks
// the other (they swap as a run of 7 closes: no copy in the interrupt, whose memcpy had it
// save three more registers for every byte)
uint8_t runs_[2][kEstopEncoded];
uint8_t* filling_ = runs_[0];
uint8_t* watched_ = runs_[1];
uint8_t run_length_ = kEstopEncoded + 1;  // capped; none counted before the first delimiter
volatile bool estop_seen_ = false;
UartLosses losses_;  // the receive interrupt's (read with interrupts off)

void watch_estop() {
    uint8_t raw[kEstopEncoded];
    int n = armtwin::cobs_decode(watched_, kEstopEncoded, raw);
    if (n == 6 && raw[0] == armtwin::ESTOP && raw[3] == 0 &&
        armtwin::crc16(raw, 4) == static_cast<uint16_t>(raw[4] | (raw[5] << 8))) {
        stepper_halt();
        estop_seen_ = true;
    }
}

}  // namespace

void uart_begin() {
    // the doubler and the frame format before the baud rate, as GRBL sets them: the chip
    // reads them at every bit, but a simulator (simavr) fixes the byte time when UBRR0L is
    // written, and the other order gave a simulated line half as fast as the real one
    UCSR0A = _BV(U2X0);
    UCSR0C = _BV(UCSZ01) | _BV(UCSZ00);  // 8N1
    UBRR0 = kUbrr;
    UCSR0B = _BV(RXEN0) | _BV(TXEN0) | _BV(RXCIE0);
    TCCR3A = 0;  // Timer3 free-running at the CPU clock: its compare is the watch's trigger
    TCCR3B = _BV(CS30);
}

bool uart_write(const uint8_t* data, size_t n) {
    uint8_t head = tx_head_;
    uint8_t free_bytes = static_cast<uint8_t>(tx_tail_ - head - 1);  // one slot stays empty
    if (n > free_bytes) return false;
    // up to the ring's end, then from its start (the interrupt only reads what head passed)
    uint8_t* ring = const_cast<uint8_t*>(tx_);
    size_t first = 256u - head < n ? 256u - head : n;
    memcpy(ring + head, data, first);
    memcpy(ring, data + first, n - first);
    tx_head_ = static_cast<uint8_t>(head + n);
    UCSR0B |= _BV(UDRIE0);  // the data-register-empty interrupt sends them
    return true;
}

bool uart_read(uint8_t& byte) {
    uint16_t tail = rx_tail_, head;
    uint8_t sreg = SREG;
    cli();  // a 16-bit index is two bytes: read it whole
    head = rx_head_;
    SREG = sreg;
    if (tail == head) return false;
    byte = rx_[tail];
    tail = static_cast<uint16_t>((tail + 1) & (kRx - 1));
    cli();
    rx_tail_ = tail;
    SREG = sreg;
    return true;
}

bool uart_estop_pending() { return estop_seen_; }

bool uart_work_waiting() { return estop_seen_ || rx_head_ != rx_tail_; }

UartLosses uart_losses() {
    uint8_t sreg = SREG;
    cli();
    UartLosses copy = losses_;
    SREG = sreg;
    return copy;
}

bool uart_take_estop() {
    uint8_t sreg = SREG;
    cli();
    bool seen = estop_seen_;
    estop_seen_ = false;
    SREG = sreg;
    return seen;
}

}  // namespace board

ISR(USART0_RX_vect) {  // buffers only: no call, so few registers to save
    using namespace board;
    PROBE_UART_PORT |= _BV(PROBE_UART_BIT);
    uint8_t flags = UCSR0A;  // its error flags belong to the byte in UDR0: read them first
    uint8_t byte = UDR0;
    if (flags & (_BV(DOR0) | _BV(FE0))) {  // a byte lost before this one; this one garbled
        if (flags & _BV(DOR0)) ++losses_.overruns;
        if (flags & _BV(FE0)) ++losses_.framing;
    }
    uint16_t head = rx_head_;
    uint16_t next = static_cast<uint16_t>((head + 1) & (kRx - 1));
    if (next != rx_tail_) {  // a full ring drops the byte: the frame fails its CRC
        rx_[head] = byte;
        rx_head_ = next;
    } else {
        ++losses_.dropped;
    }
    uint8_t length = run_length_;
    if (byte != 0) {
        if (length < kEstopEncoded) filling_[length] = byte;
        if (length <= kEstopEncoded) run_length_ = static_cast<uint8_t>(length + 1);
    } else {
        if (length == kEstopEncoded) {  // an ESTOP's length: the watch checks it at once
            uint8_t* full = filling_;
            filling_ = watched_;
            watched_ = full;
            OCR3A = static_cast<uint16_t>(TCNT3 + 16);
            TIFR3 = _BV(OCF3A);
            TIMSK3 |= _BV(OCIE3A);
        }
        run_length_ = 0;
    }
    PROBE_UART_PORT &= static_cast<uint8_t>(~_BV(PROBE_UART_BIT));
}

// the e-stop watch, armed by the receive interrupt; interrupts on, so bytes keep coming
ISR(TIMER3_COMPA_vect, ISR_NOBLOCK) {
    using namespace board;
    // (ISR_NOBLOCK's sei comes first: entering cleared OCF3A, and the source goes off
    // before the compare can match again, 4 ms on)
    TIMSK3 &= static_cast<uint8_t>(~_BV(OCIE3A));
    PROBE_WATCH_PORT |= _BV(PROBE_WATCH_BIT);
    watch_estop();
    PROBE_WATCH_PORT &= static_cast<uint8_t>(~_BV(PROBE_WATCH_BIT));
}

ISR(USART0_UDRE_vect) {
    using namespace board;
    PROBE_UART_PORT |= _BV(PROBE_UART_BIT);
    uint8_t tail = tx_tail_;
    if (tail == tx_head_) {
        UCSR0B &= static_cast<uint8_t>(~_BV(UDRIE0));  // nothing left: quiet
    } else {
        UDR0 = tx_[tail];
        tx_tail_ = static_cast<uint8_t>(tail + 1);
    }
    PROBE_UART_PORT &= static_cast<uint8_t>(~_BV(PROBE_UART_BIT));
}
