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

// The receive interrupt, in assembly: it only buffers, as the C it replaces did line by line
// (kept in the comments), in ~80 cycles where the C took ~115 with its register saves. A
// frame arrives at the line's full rate, a byte every 160 cycles, and while STATE goes out
// the transmit interrupt takes ~50 of them too: with the C's 115 the two left nothing for
// the step interrupts, whose steps then came up to 0.5 ms late (firmware/README.md, "Even
// steps"). r1 is not relied on (an interrupt can come in the middle of a multiplication).
ISR(USART0_RX_vect, ISR_NAKED) {
    using namespace board;
    asm volatile(
        "push r24\n\t"
        "in r24, __SREG__\n\t"
        "push r24\n\t"
        "push r25\n\t"
        "push r30\n\t"
        "push r31\n\t"
        "sbi %[probe], %[pbit]\n\t"
        "lds r25, %[ucsra]\n\t"     // its error flags belong to the byte in UDR0: first
        "lds r24, %[udr]\n\t"
        "andi r25, %[errors]\n\t"
        "breq 1f\n\t"               // a byte lost before this one (DOR0); this one garbled
        "sbrs r25, %[dor]\n\t"
        "rjmp 2f\n\t"
        "lds r30, %[overruns]\n\t"  // ++losses_.overruns
        "lds r31, %[overruns]+1\n\t"
        "adiw r30, 1\n\t"
        "sts %[overruns]+1, r31\n\t"
        "sts %[overruns], r30\n\t"
        "2: sbrs r25, %[fe]\n\t"
        "rjmp 1f\n\t"
        "lds r30, %[framing]\n\t"   // ++losses_.framing
        "lds r31, %[framing]+1\n\t"
        "adiw r30, 1\n\t"
        "sts %[framing]+1, r31\n\t"
        "sts %[framing], r30\n\t"
        "1: lds r30, %[head]\n\t"   // next = (rx_head_ + 1) & (kRx - 1)
        "lds r31, %[head]+1\n\t"
        "adiw r30, 1\n\t"
        "andi r31, %[himask]\n\t"
        "lds r25, %[tail]\n\t"      // next == rx_tail_: the ring is full, the byte dropped
        "cp r30, r25\n\t"
        "lds r25, %[tail]+1\n\t"
        "cpc r31, r25\n\t"
        "brne 10f\n\t"
        "rjmp 7f\n\t"
        "10: sts %[head]+1, r31\n\t" // rx_head_ = next; rx_[head] = byte
        "sts %[head], r30\n\t"
        "sbiw r30, 1\n\t"
        "andi r31, %[himask]\n\t"
        "subi r30, lo8(-(%[ring]))\n\t"
        "sbci r31, hi8(-(%[ring]))\n\t"
        "st Z, r24\n\t"
        "3: lds r25, %[length]\n\t" // the run since the last delimiter
        "tst r24\n\t"
        "breq 5f\n\t"
        "cpi r25, %[estop]\n\t"     // a byte: filling_[length] = byte while length < 7
        "brsh 4f\n\t"
        "lds r30, %[filling]\n\t"
        "lds r31, %[filling]+1\n\t"
        "add r30, r25\n\t"
        "brcc 8f\n\t"
        "inc r31\n\t"
        "8: st Z, r24\n\t"
        "4: cpi r25, %[estop]+1\n\t" // run_length_ = length + 1 while length <= 7
        "brsh 6f\n\t"
        "inc r25\n\t"
        "sts %[length], r25\n\t"
        "rjmp 6f\n\t"
        "5: cpi r25, %[estop]\n\t"  // a delimiter closing a run of an ESTOP's length
        "brne 9f\n\t"
        "lds r30, %[filling]\n\t"   // swap filling_ and watched_
        "lds r31, %[filling]+1\n\t"
        "lds r24, %[watched]\n\t"
        "sts %[filling], r24\n\t"
        "lds r24, %[watched]+1\n\t"
        "sts %[filling]+1, r24\n\t"
        "sts %[watched], r30\n\t"
        "sts %[watched]+1, r31\n\t"
        "lds r30, %[tcnt3]\n\t"     // the watch at once: OCR3A = TCNT3 + 16, armed
        "lds r31, %[tcnt3]+1\n\t"
        "adiw r30, 16\n\t"
        "sts %[ocr3a]+1, r31\n\t"
        "sts %[ocr3a], r30\n\t"
        "ldi r24, %[ocf3a]\n\t"
        "out %[tifr3], r24\n\t"
        "lds r24, %[timsk3]\n\t"
        "ori r24, %[ocie3a]\n\t"
        "sts %[timsk3], r24\n\t"
        "9: ldi r25, 0\n\t"         // run_length_ = 0
        "sts %[length], r25\n\t"
        "6: cbi %[probe], %[pbit]\n\t"
        "pop r31\n\t"
        "pop r30\n\t"
        "pop r25\n\t"
        "pop r24\n\t"
        "out __SREG__, r24\n\t"
        "pop r24\n\t"
        "reti\n\t"
        "7: lds r30, %[dropped]\n\t" // ++losses_.dropped
        "lds r31, %[dropped]+1\n\t"
        "adiw r30, 1\n\t"
        "sts %[dropped]+1, r31\n\t"
        "sts %[dropped], r30\n\t"
        "rjmp 3b\n\t"
        :: [probe] "I"(_SFR_IO_ADDR(PROBE_UART_PORT)), [pbit] "I"(PROBE_UART_BIT),
           [ucsra] "n"(_SFR_MEM_ADDR(UCSR0A)), [udr] "n"(_SFR_MEM_ADDR(UDR0)),
           [errors] "M"(_BV(DOR0) | _BV(FE0)), [dor] "I"(DOR0), [fe] "I"(FE0),
           [overruns] "i"(&losses_.overruns), [framing] "i"(&losses_.framing),
           [dropped] "i"(&losses_.dropped), [head] "i"(&rx_head_), [tail] "i"(&rx_tail_),
           [himask] "M"((kRx - 1) >> 8), [ring] "i"(rx_), [length] "i"(&run_length_),
           [estop] "M"(kEstopEncoded), [filling] "i"(&filling_), [watched] "i"(&watched_),
           [tcnt3] "n"(_SFR_MEM_ADDR(TCNT3)), [ocr3a] "n"(_SFR_MEM_ADDR(OCR3A)),
           [ocf3a] "M"(_BV(OCF3A)), [tifr3] "I"(_SFR_IO_ADDR(TIFR3)),
           [timsk3] "n"(_SFR_MEM_ADDR(TIMSK3)), [ocie3a] "M"(_BV(OCIE3A)));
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

// The transmit interrupt, in assembly (~45 cycles, ~62 in C): the next byte of the ring
// into UDR0, or, the ring empty, this interrupt off (UDRIE0).
ISR(USART0_UDRE_vect, ISR_NAKED) {
    using namespace board;
    asm volatile(
        "push r24\n\t"
        "in r24, __SREG__\n\t"
        "push r24\n\t"
        "push r30\n\t"
        "push r31\n\t"
        "sbi %[probe], %[pbit]\n\t"
        "lds r30, %[tail]\n\t"
        "lds r24, %[head]\n\t"
        "cp r30, r24\n\t"
        "breq 1f\n\t"
        "ldi r31, 0\n\t"            // UDR0 = tx_[tail]; tx_tail_ = tail + 1 (a byte wraps)
        "subi r30, lo8(-(%[ring]))\n\t"
        "sbci r31, hi8(-(%[ring]))\n\t"
        "ld r24, Z\n\t"
        "sts %[udr], r24\n\t"
        "lds r24, %[tail]\n\t"
        "inc r24\n\t"
        "sts %[tail], r24\n\t"
        "rjmp 2f\n\t"
        "1: lds r24, %[ucsrb]\n\t"  // nothing left: quiet
        "andi r24, %[quiet]\n\t"
        "sts %[ucsrb], r24\n\t"
        "2: cbi %[probe], %[pbit]\n\t"
        "pop r31\n\t"
        "pop r30\n\t"
        "pop r24\n\t"
        "out __SREG__, r24\n\t"
        "pop r24\n\t"
        "reti\n\t"
        :: [probe] "I"(_SFR_IO_ADDR(PROBE_UART_PORT)), [pbit] "I"(PROBE_UART_BIT),
           [tail] "i"(&tx_tail_), [head] "i"(&tx_head_), [ring] "i"(tx_),
           [udr] "n"(_SFR_MEM_ADDR(UDR0)), [ucsrb] "n"(_SFR_MEM_ADDR(UCSR0B)),
           [quiet] "M"(0xFF & ~_BV(UDRIE0)));
}
