#include "stepper.h"

#include <avr/interrupt.h>
#include <stddef.h>
#include <util/atomic.h>

#include "pins.h"

namespace board {

namespace {

constexpr uint16_t kTicksPerUs = F_CPU / 8 / 1000000;  // Timer1 (and Timer5) at F_CPU / 8
constexpr uint16_t kSegmentTicks = kSegmentUs * kTicksPerUs;  // 8,000
constexpr uint16_t kLeadTicks = kLeadUs * kTicksPerUs;
// a step whose time has passed (its interrupt came late) comes this soon instead: 2 us, past
// the drivers' direction set-up time (DRV8825 650 ns)
constexpr uint16_t kSoonTicks = 4;
// steps per joint per segment at most: 16,000 steps/s, 1.9 times the fastest joint's (j4 at
// 3.3 rad/s, 8,400 steps/s); a goal further on is reached in later segments
constexpr uint8_t kMaxSteps = 64;
// the step pulse's high time is the work between its edges (>= 12 cycles on every path) and
// this: >= 2 us (A4988 needs 1 us, DRV8825 1.9 us, TMC2209 0.1 us)
constexpr uint8_t kPulseTailCycles = 24;

// One segment's steps for a joint: the first at `at` (Timer ticks), then every `interval`
// ticks and `fraction` 256ths, `count` of them, up or down.
struct Plan {
    uint16_t at, interval;
    uint8_t fraction, count;
    bool up;
};

// A joint's step interrupt's state (the main loop's only with interrupts off).
struct Run {
    uint8_t left;  // steps left in the segment being run (its interrupt armed while > 0)
    int8_t dir;
    uint16_t interval;
    uint8_t fraction, carry;  // the 256ths of a tick accumulated
    bool queued;              // `next` holds the segment after it
    Plan next;
};

// counts: the steps made (16 bits hold every joint's travel, +-7,560 counts, and spare the
// step interrupt two registers)
volatile int16_t position_[4];
Run run_[4];
// the step vectors' assembly reads a Run by these offsets
static_assert(offsetof(Run, dir) == 1 && offsetof(Run, interval) == 2 &&
              offsetof(Run, fraction) == 4 && offsetof(Run, carry) == 5 &&
              offsetof(Run, queued) == 6 && offsetof(Run, next) == 7 &&
              offsetof(Plan, interval) == 2 && offsetof(Plan, fraction) == 4 &&
              offsetof(Plan, count) == 5 && offsetof(Plan, up) == 6, "Run's layout");
volatile bool halted_ = false;  // an e-stop latched until the controller leaves ESTOP
volatile uint8_t limits_ = 0;   // the switches that stopped the steps (protocol bits)
uint8_t switches_ = 0;          // the switch pins at the last step interrupt
uint8_t depth_ = 0;             // step interrupts running (they nest): the probe's
// the main loop's: the next segment's start (Timer ticks); per joint its continuous position
// once every step planned is made (1/256 counts; it rounds to the count it will be at);
// `resync_` (set by stop_all, wherever it runs): a halt or a switch dropped planned steps, so
// plan again from the steps made
uint16_t start_;
int32_t x_end_[4];
volatile bool resync_ = false;
// j2's next step (Timer1 ticks) and how many of Timer2's compare matches (one every 256
// ticks) come before it: its compare is emulated on Timer2 (arm_j2)
uint16_t j2_at_;
volatile uint8_t j2_wraps_;
// per joint the last segment's span (1/256 counts) and its ticks per count (x 256): a steady
// rate plans the same span again without the division (~600 cycles on the AVR)
uint32_t span_[4], per_[4];

// the count a continuous position (1/256 counts) rounds to, halves up
inline int32_t rounded(int32_t x) { return (x + 128) >> 8; }

inline void set(volatile uint8_t& port, uint8_t bit, bool high) {
    if (high) port |= static_cast<uint8_t>(1u << bit); else port &= static_cast<uint8_t>(~(1u << bit));
}

// `at`, or soon if its time has passed (a 16-bit timeline: every time planned is within a
// lead and a segment, 7 ms, of now)
inline __attribute__((always_inline)) uint16_t due(uint16_t at, uint16_t now) {
    return static_cast<int16_t>(at - now) < static_cast<int16_t>(kSoonTicks)
        ? static_cast<uint16_t>(now + kSoonTicks) : at;
}

// j2's step at `at` (Timer1 ticks; interrupts off). j2's compare is Timer2's (8-bit, at
// F_CPU / 32: 2 us ticks), the one timer whose interrupts the AVR serves before Timer1's and
// the UART's: Timer4's came after the UART's, and while a frame arrived during a STATE the
// two UART interrupts kept it waiting up to 260 us (a step interval 30 % off). Its compare
// matches every 256 ticks (512 us); the matches before `at` are counted off in its
// interrupt. `at` is rounded to Timer2's 2 us, and a match is never set for the tick Timer2
// is in or the next (it could come at once): such a step comes up to 4 us later.
inline __attribute__((always_inline)) void arm_j2(uint16_t at) {
    uint16_t now = TCNT1;
    uint8_t now2 = TCNT2;
    // in Timer2's ticks (4 of Timer1's), rounded to the nearest
    uint16_t delta = static_cast<uint16_t>((due(at, now) - now + 2) >> 2);
    if ((delta & 0xFF) < 2) delta = static_cast<uint16_t>(delta + 2);
    j2_at_ = static_cast<uint16_t>(now + (delta << 2));
    OCR2A = static_cast<uint8_t>(now2 + delta);
    uint16_t first = static_cast<uint16_t>(((delta - 1) & 0xFF) + 1);
    j2_wraps_ = static_cast<uint8_t>((delta - first) >> 8);
    TIFR2 = _BV(OCF2A);
    TIMSK2 |= _BV(OCIE2A);
}

// Start joint j's segment `p` (interrupts off): its direction, then its compare at the first
// step (a stale compare flag cleared, so it does not fire at once).
inline __attribute__((always_inline)) void load(uint8_t j, const Plan& p) {
    Run& r = run_[j];
    r.left = p.count;
    r.dir = p.up ? 1 : -1;
    r.interval = p.interval;
    r.fraction = p.fraction;
    r.carry = 0;
    // a Timer1 channel's compare at the first step, its stale flag cleared, armed
#define ARM_TIMER1(OCR, OCF, OCIE)      \
    OCR = due(p.at, TCNT1);             \
    TIFR1 = _BV(OCF);                   \
    TIMSK1 |= _BV(OCIE)
    switch (j) {  // (the channels by speed: the AVR serves a lower vector first)
        case 0:
            set(J1_DIR_PORT, J1_DIR_BIT, p.up);
            ARM_TIMER1(OCR1B, OCF1B, OCIE1B);
            break;
        case 1:
            set(J2_DIR_PORT, J2_DIR_BIT, p.up);
            arm_j2(p.at);
            break;
        case 2:
            set(J3_DIR_PORT, J3_DIR_BIT, p.up);
            ARM_TIMER1(OCR1C, OCF1C, OCIE1C);
            break;
        default:
            set(J4_DIR_PORT, J4_DIR_BIT, p.up);
            ARM_TIMER1(OCR1A, OCF1A, OCIE1A);
            break;
    }
#undef ARM_TIMER1
}

bool armed(uint8_t j) {
    switch (j) {
        case 0: return TIMSK1 & _BV(OCIE1B);
        case 1: return TIMSK2 & _BV(OCIE2A);
        case 2: return TIMSK1 & _BV(OCIE1C);
        default: return TIMSK1 & _BV(OCIE1A);
    }
}

// Every joint's steps stop (interrupts off): the compares disarmed, the plans dropped.
void stop_all() {
    resync_ = true;
    TIMSK1 &= static_cast<uint8_t>(~(_BV(OCIE1A) | _BV(OCIE1B) | _BV(OCIE1C)));
    TIMSK2 &= static_cast<uint8_t>(~_BV(OCIE2A));
    for (Run& r : run_) {
        r.left = 0;
        r.queued = false;
    }
}

// Joint j's steps for the segment from `start`, from x_end_[j] to `x1` (1/256 counts).
// Planned smooth, where the continuous position crosses each count's half-way point at the
// segment's constant rate (a steady rate is then evenly stepped across segments); else (late,
// after a resync, capped) spread evenly over it. Returns the steps (0: none).
uint8_t plan(uint8_t j, int32_t x1, uint16_t start, bool smooth, Plan& p) {
    int32_t x0 = x_end_[j], from = rounded(x0);
    int32_t count = rounded(x1) - from;
    bool capped = count > kMaxSteps || count < -kMaxSteps;
    if (capped) count = count > 0 ? kMaxSteps : -kMaxSteps;
    x_end_[j] = capped ? (from + count) * 256 : x1;  // (capped: from a whole count next time)
    if (count == 0) return 0;
    p.up = count > 0;
    p.count = static_cast<uint8_t>(p.up ? count : -count);
    if (smooth && !capped) {
        uint32_t span = static_cast<uint32_t>(p.up ? x1 - x0 : x0 - x1);  // 1/256 counts
        // to the first half-way point: (0, 256] 256ths of a count
        uint32_t first = static_cast<uint32_t>(p.up ? from * 256 + 128 - x0
                                                    : x0 - (from * 256 - 128));
        if (p.count == 1) {
            p.at = static_cast<uint16_t>(start + first * kSegmentTicks / span);
            p.interval = p.fraction = 0;
        } else {  // span > 256: ticks per count (x 256) below 2,040,000
            if (span != span_[j]) {
                span_[j] = span;
                per_[j] = (static_cast<uint32_t>(kSegmentTicks) << 16) / span;
            }
            uint32_t per = per_[j];
            p.at = static_cast<uint16_t>(start + ((first * per) >> 16));
            p.interval = static_cast<uint16_t>(per >> 8);
            p.fraction = static_cast<uint8_t>(per);
        }
    } else {
        uint32_t per = (static_cast<uint32_t>(kSegmentTicks) << 8) / p.count;
        p.at = static_cast<uint16_t>(start + (per >> 9));  // half an interval in
        p.interval = static_cast<uint16_t>(per >> 8);
        p.fraction = static_cast<uint8_t>(per);
    }
    return p.count;
}

}  // namespace

void stepper_begin(const int32_t start[4]) {
    for (uint8_t j = 0; j < 4; ++j) {
        position_[j] = static_cast<int16_t>(start[j]);
        x_end_[j] = start[j] * 256;
    }
    // the enable pins' levels (off: high) before they become outputs: an output's reset
    // level is low, which enabled every driver for ~2 us of setup() (the simulated board's
    // power log showed it)
    stepper_enable(false, false);
    DDRF |= _BV(J1_STEP_BIT) | _BV(J1_DIR_BIT) | _BV(J2_STEP_BIT) | _BV(J2_DIR_BIT) |
            _BV(J2_EN_BIT);
    DDRD |= _BV(J1_EN_BIT);
    DDRL |= _BV(J3_STEP_BIT) | _BV(J3_DIR_BIT);
    DDRK |= _BV(J3_EN_BIT);
    DDRA |= _BV(J4_STEP_BIT) | _BV(J4_DIR_BIT) | _BV(J4_EN_BIT);
    BRAKE_DDR |= _BV(BRAKE_BIT);
    DDRB |= _BV(PROBE_ISR_BIT) | _BV(PROBE_CONTROL_BIT) | _BV(PROBE_WORK_BIT) |
            _BV(PROBE_UART_BIT) | _BV(PROBE_LOOP_BIT) | _BV(PROBE_WATCH_BIT);
    // Timer1 (steps), Timer2 (j2's steps) and Timer5 (the loop's alarm) free-running in normal
    // mode (the Arduino core set them up for PWM: no output compare pin stays connected, the
    // pump's and the valve's on Timer2 among them), started together with their prescalers
    // held
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        GTCCR = _BV(TSM) | _BV(PSRASY) | _BV(PSRSYNC);
        TCCR1A = TCCR5A = TCCR2A = 0;
        TCCR1C = TCCR5C = 0;
        TCCR1B = _BV(CS11);
        TCCR5B = _BV(CS51);
        TCCR2B = _BV(CS21) | _BV(CS20);  // F_CPU / 32
        TCNT1 = TCNT5 = 0;
        TCNT2 = 0;
        TIMSK2 = 0;
        TIMSK1 = 0;
        start_ = kLeadTicks;
        OCR5A = 0;  // the main loop's alarm for the first segment
        TIFR5 = _BV(OCF5A);
        TIMSK5 = _BV(OCIE5A);
        GTCCR = 0;
    }
}

void stepper_enable(bool on, bool release) {
    // atomic: an e-stop's halt in the receive interrupt between the check and the writes
    // would otherwise be undone until the loop's next pass (and PORTK's write is a
    // read-modify-write of three instructions)
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        on = on && !halted_;
        set(J1_EN_PORT, J1_EN_BIT, !on);
        set(J2_EN_PORT, J2_EN_BIT, !on);
        set(J3_EN_PORT, J3_EN_BIT, !on);
        set(J4_EN_PORT, J4_EN_BIT, !on);
        set(BRAKE_PORT, BRAKE_BIT, on && release);  // never free without holding torque
    }
}

bool stepper_due() {
    uint16_t now;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { now = TCNT1; }  // (the interrupts use its TEMP too)
    return static_cast<int16_t>(now - static_cast<uint16_t>(start_ - kLeadTicks)) >= 0;
}

void stepper_segment(const int32_t goal[4]) {
    uint16_t start = start_, now;
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { now = TCNT1; }
    // planned late (past its lead): from now on, not from where the last segment ended
    bool late = static_cast<int16_t>(start - now) < static_cast<int16_t>(kSoonTicks);
    if (late) start = static_cast<uint16_t>(now + kSoonTicks);
    start_ = static_cast<uint16_t>(start + kSegmentTicks);
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        OCR5A = static_cast<uint16_t>(start_ - kLeadTicks);  // wake the loop for the next
        if (resync_ && !halted_ && !limits_) {  // every joint stopped: from the steps made
            for (uint8_t j = 0; j < 4; ++j) {
                x_end_[j] = static_cast<int32_t>(position_[j]) * 256;
            }
            resync_ = false;
            late = true;  // (spread evenly: no continuous position to go on from)
        }
    }
    if (resync_) return;
    for (uint8_t j = 0; j < 4; ++j) {
        Plan p;
        if (!plan(j, goal[j], start, !late, p)) continue;
        ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
            if (resync_) {
                // an e-stop or a switch came while this was planned: it is dropped
            } else if (!armed(j)) {
                load(j, p);
            } else if (!run_[j].queued) {
                run_[j].next = p;
                run_[j].queued = true;
            } else {  // the last segment's steps still queued (never when on time): this
                int32_t back = rounded(x_end_[j]) - (p.up ? p.count : -p.count);
                x_end_[j] = back * 256;  // one's come later
            }
        }
    }
}

void stepper_halt() {
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        halted_ = true;
        stop_all();
        stepper_enable(false, false);
    }
}

void stepper_release(bool (*still_stopped)()) {
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        if (!still_stopped()) halted_ = false;
    }
}

bool stepper_halted() { return halted_; }

uint8_t stepper_limits() { return limits_; }

void stepper_clear_limits(uint8_t taken) {
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) { limits_ &= static_cast<uint8_t>(~taken); }
}

void stepper_position(int32_t out[4]) {
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        for (uint8_t j = 0; j < 4; ++j) out[j] = position_[j];
    }
}

void stepper_planned(int32_t out[4]) {
    if (resync_ || halted_ || limits_) {
        stepper_position(out);
        return;
    }
    for (uint8_t j = 0; j < 4; ++j) out[j] = rounded(x_end_[j]);
}

}  // namespace board

// The four limit switches' pins in one byte (they share no bit): j1 PE5, j2 PJ1, j3 PD3,
// j4 PE4, high when a switch is open (tripped, or a broken wire).
#define SWITCH_PINS() static_cast<uint8_t>((PINE & 0x30) | (PINJ & 0x02) | (PIND & 0x08))

// The step interrupts. Each joint's compare vector is naked assembly (below); for j4, j1 and
// j3 (Timer1) it makes the whole step with interrupts off, ~75 cycles, whenever every
// switch is closed: the usual case. What it cannot do it hands to "the rest", this C, an
// interrupt routine of its own: a switch open or tripping, a joint stopped, and for j2 every
// step (its vector only raises the pin: Timer2's compare in C, arm_j2). Why so: at
// 1,000,000 baud a frame arriving while STATE goes out kept the UART's two interrupts ~170 of
// every 160 cycles busy (~125 since they are assembly too, uart.cpp), and any step code
// that let them in (as GRBL's stepper interrupt does) crawled at one instruction per
// interrupt: its next compare came up to 0.5 ms late, two steps then 15 us apart; step code
// that held them off for its ~110 cycles of C overran the UART. The rest runs with interrupts
// on from its first instruction, and off only for its work (~3 us each part): it reads the
// switches (a hard limit, as GRBL's: one that trips stops every joint's steps here, the
// drivers holding, until the controller has taken it), raises the step pin unless the
// vector did, and counts the step (a step whose pin is up is always counted, a halt or a
// switch meanwhile or not); the pin falls; then, unless a halt or a switch stopped every
// joint meanwhile, it sets the compare for the next (the 16-bit compare and count registers
// share one byte buffer: no other step interrupt may come between their two bytes), or
// starts the queued segment, or disarms. The direction pins change only between segments,
// >= 2 us before a step.
#define STEP_INTERRUPT(J, BASE, SET_NEXT, TIMSK, OCIE, STEP_PORT, STEP_BIT)             \
    do {                                                                             \
        using namespace board;                                                       \
        Run& r = run_[J];                                                            \
        cli();                                                                       \
        if (depth_++ == 0) PROBE_ISR_PORT |= _BV(PROBE_ISR_BIT);                      \
        uint8_t pins = SWITCH_PINS();                                                \
        uint8_t tripped = static_cast<uint8_t>(pins & ~switches_);                   \
        switches_ = pins;                                                            \
        bool raised = STEP_PORT & _BV(STEP_BIT);                                     \
        if (tripped) {                                                               \
            stop_all();                                                              \
            limits_ |= static_cast<uint8_t>(((tripped & 0x20) ? 0x04 : 0) |          \
                                            ((tripped & 0x02) ? 0x08 : 0) |          \
                                            ((tripped & 0x08) ? 0x10 : 0) |          \
                                            ((tripped & 0x10) ? 0x20 : 0));          \
        } else if (!raised && r.left) {                                              \
            STEP_PORT |= _BV(STEP_BIT);                                              \
            raised = true;                                                           \
        }                                                                            \
        if (raised) {                                                                \
            position_[J] += r.dir;                                                   \
            uint8_t left = r.left ? --r.left : 0;                                    \
            sei();  /* the next step's time (an OCR read needs no byte buffer) */    \
            uint16_t at = 0;                                                         \
            if (left) {                                                              \
                uint8_t carry = r.carry;                                             \
                r.carry = static_cast<uint8_t>(carry + r.fraction);                  \
                at = static_cast<uint16_t>(BASE + r.interval + (r.carry < carry ? 1 : 0)); \
            }                                                                        \
            __builtin_avr_delay_cycles(kPulseTailCycles);                            \
            STEP_PORT &= static_cast<uint8_t>(~_BV(STEP_BIT));                       \
            cli();  /* the pin is down before the compare can come again */          \
            if (halted_ || limits_) {                                                \
                /* stopped meanwhile (stop_all disarmed it): nothing more */         \
            } else if (left) {                                                       \
                SET_NEXT(at);                                                        \
            } else if (r.queued) {                                                   \
                r.queued = false;                                                    \
                load(J, r.next);                                                     \
            } else {                                                                 \
                TIMSK &= static_cast<uint8_t>(~_BV(OCIE));                           \
            }                                                                        \
        }                                                                            \
        if (--depth_ == 0) PROBE_ISR_PORT &= static_cast<uint8_t>(~_BV(PROBE_ISR_BIT)); \
        sei(); /* the registers' restore with interrupts on too */                   \
    } while (0)

// j2's vector (and the pins' macros both kinds use): the step pin up at once when every switch
// is closed (PJ1 is beyond SBIC's reach: read into r24) and the joint has steps left, then
// the jump to the rest, with SREG and r24 as the vector found them. `RAISE` sets the pin
// (%[port], %[bit]); j3's ports, PORTL, are beyond SBI's reach too.
#define RAISE_IO "sbi %[port], %[bit]\n\t"
#define RAISE_MEM "lds r24, %[port]\n\tori r24, %[mask]\n\tsts %[port], r24\n\t"
// a naked vector's entry and exit: r24 and SREG saved, and restored as the vector found them
#define SAVE_R24_SREG "push r24\n\tin r24, __SREG__\n\tpush r24\n\t"
#define RESTORE_R24_SREG "pop r24\n\tout __SREG__, r24\n\tpop r24\n\t"
// (j2's) a match before the step's: one fewer to come, and back (label 2)
#define SKIP_WRAPS "lds r24, %[wraps]\n\tsubi r24, 1\n\tbrcs 3f\n\tsts %[wraps], r24\n\trjmp 2f\n\t3:\n\t"
#define STEP_VECTOR(VECTOR, J, REST, SKIP, RAISE, PORT_ADDRESS, BIT)                     \
    extern "C" void REST() __attribute__((interrupt, used));                         \
    ISR(VECTOR, ISR_NAKED) {                                                         \
        asm volatile(                                                                \
            SAVE_R24_SREG                                                            \
            SKIP                                                                     \
            "lds r24, %[pinj]\n\t"                                                   \
            "andi r24, 0x02\n\t"                                                     \
            "brne 1f\n\t"                                                            \
            "sbic %[pine], 5\n\t"                                                    \
            "rjmp 1f\n\t"                                                            \
            "sbic %[pine], 4\n\t"                                                    \
            "rjmp 1f\n\t"                                                            \
            "sbic %[pind], 3\n\t"                                                    \
            "rjmp 1f\n\t"                                                            \
            "lds r24, %[left]\n\t"                                                   \
            "tst r24\n\t"                                                            \
            "breq 1f\n\t"                                                            \
            RAISE                                                                    \
            "1:\n\t"                                                                 \
            RESTORE_R24_SREG                                                         \
            "jmp " #REST "\n\t"                                                      \
            "2:\n\t"                                                                 \
            RESTORE_R24_SREG                                                         \
            "reti\n\t"                                                               \
            :: [pinj] "n"(_SFR_MEM_ADDR(PINJ)), [pine] "I"(_SFR_IO_ADDR(PINE)),      \
               [pind] "I"(_SFR_IO_ADDR(PIND)), [left] "i"(&board::run_[J].left),     \
               [port] "n"(PORT_ADDRESS), [bit] "I"(BIT), [mask] "n"(1 << (BIT)),     \
               [wraps] "i"(&board::j2_wraps_));                                      \
    }                                                                                \
    void REST()

#define SET_OCR1A(at) OCR1A = due(at, TCNT1)
#define SET_OCR1B(at) OCR1B = due(at, TCNT1)
#define SET_OCR1C(at) OCR1C = due(at, TCNT1)
#define LOWER_IO "cbi %[port], %[bit]\n\t"
#define LOWER_MEM "lds r24, %[port]\n\tandi r24, %[unmask]\n\tsts %[port], r24\n\t"
#define DIR_UP_IO "sbi %[dport], %[dbit]\n\t"
#define DIR_DOWN_IO "cbi %[dport], %[dbit]\n\t"
#define DIR_UP_MEM "lds r24, %[dport]\n\tori r24, %[dmask]\n\tsts %[dport], r24\n\t"
#define DIR_DOWN_MEM "lds r24, %[dport]\n\tandi r24, %[dunmask]\n\tsts %[dport], r24\n\t"

// A Timer1 joint's vector: with every switch closed and steps left in its segment, the whole
// step with interrupts off. A byte the UART received and no interrupt has read yet is read
// first, by the receive interrupt's own code called here (its RETI sets I; the CLI after it
// runs before any interrupt can come): the UART never waits behind a step (with three
// joints' steps due at once it overran 0.7 % of a setpoint stream's bytes). Then: the pin
// up; the step counted; the next compare at the last one + the interval (and the
// fraction's carry), or, the segment's last step made, the queued segment's first (its
// direction pin set, >= 2 us before it) or the compare disarmed; soon if that time has
// passed; the pin down (>= 2 us up); the probe raised only if it was down (T remembers);
// the registers restored with interrupts on. A Run is read by its fields' offsets
// (static_assert above).
#define FAST_STEP_VECTOR(VECTOR, J, REST, OCR, OCIE, RAISE, LOWER, PORT_ADDRESS, BIT,     \
                         DIR_UP, DIR_DOWN, DIR_ADDRESS, DIR_BIT)                     \
    extern "C" void REST() __attribute__((interrupt, used));                         \
    ISR(VECTOR, ISR_NAKED) {                                                         \
        asm volatile(                                                                \
            SAVE_R24_SREG                                                            \
            "lds r24, %[pinj]\n\t"                                                   \
            "andi r24, 0x02\n\t"                                                     \
            "breq 8f\n\t"                                                            \
            "rjmp 1f\n\t"                                                            \
            "8: sbic %[pine], 5\n\t"                                                 \
            "rjmp 1f\n\t"                                                            \
            "sbic %[pine], 4\n\t"                                                    \
            "rjmp 1f\n\t"                                                            \
            "sbic %[pind], 3\n\t"                                                    \
            "rjmp 1f\n\t"                                                            \
            "sts %[switches], r24\n\t" /* all closed (r24 is 0): as the rest would */ \
            "lds r24, %[ucsra]\n\t"  /* a received byte waiting: the receive */      \
            "sbrs r24, %[rxc]\n\t"   /* interrupt's work first, here (its RETI sets */ \
            "rjmp 11f\n\t"           /* I: the next instruction, CLI, runs before any */ \
            "call __vector_25\n\t"   /* interrupt) */                                \
            "cli\n\t"                                                                \
            "11:\n\t"                                                                \
            "lds r24, %[run]\n\t"                                                   \
            "tst r24\n\t"                                                            \
            "brne 9f\n\t"                                                            \
            "rjmp 1f\n\t" /* stopped: the rest */                                    \
            "9:\n\t"                                                                 \
            RAISE                                                                    \
            "clt\n\t"                                                                \
            "sbic %[probe], %[pbit]\n\t"                                             \
            "rjmp 2f\n\t"                                                            \
            "sbi %[probe], %[pbit]\n\t"                                              \
            "set\n\t"                                                                \
            "2: push r25\n\t"                                                        \
            "push r30\n\t"                                                           \
            "push r31\n\t"                                                           \
            "lds r30, %[pos]\n\t"                                                    \
            "lds r31, %[pos]+1\n\t"                                                  \
            "lds r25, %[run]+1\n\t"                                                    \
            "sbrc r25, 7\n\t"                                                        \
            "rjmp 3f\n\t"                                                            \
            "adiw r30, 1\n\t"                                                        \
            "rjmp 4f\n\t"                                                            \
            "3: sbiw r30, 1\n\t"                                                     \
            "4: sts %[pos]+1, r31\n\t"                                               \
            "sts %[pos], r30\n\t"                                                    \
            "lds r24, %[run]\n\t"                                                   \
            "dec r24\n\t"                                                            \
            "sts %[run], r24\n\t"                                                   \
            "breq 12f\n\t" /* its segment's last step */                             \
            "lds r30, %[ocr]\n\t" /* the next: the last + the interval */            \
            "lds r31, %[ocr]+1\n\t"                                                  \
            "lds r24, %[run]+2\n\t"                                               \
            "lds r25, %[run]+3\n\t"                                             \
            "add r30, r24\n\t"                                                       \
            "adc r31, r25\n\t"                                                       \
            "lds r24, %[run]+5\n\t"                                                  \
            "lds r25, %[run]+4\n\t"                                               \
            "add r24, r25\n\t"                                                       \
            "sts %[run]+5, r24\n\t"                                                  \
            "brcc 5f\n\t"                                                            \
            "adiw r30, 1\n\t"                                                        \
            "5: lds r24, %[tcnt]\n\t" /* or soon if that has passed */               \
            "lds r25, %[tcnt]+1\n\t"                                                 \
            "adiw r24, %[soon]\n\t"                                                  \
            "cp r30, r24\n\t"                                                        \
            "cpc r31, r25\n\t"                                                       \
            "brpl 6f\n\t"                                                            \
            "movw r30, r24\n\t"                                                      \
            "6: sts %[ocr]+1, r31\n\t"                                               \
            "sts %[ocr], r30\n\t"                                                    \
            "rjmp 14f\n\t"                                                           \
            "12: lds r25, %[run]+6\n\t"                                             \
            "tst r25\n\t"                                                            \
            "brne 13f\n\t"                                                           \
            "lds r25, %[timsk]\n\t" /* none queued: disarmed */                      \
            "andi r25, %[quiet]\n\t"                                                 \
            "sts %[timsk], r25\n\t"                                                  \
            "rjmp 14f\n\t"                                                           \
            "13: sts %[run]+6, r24\n\t" /* the queued one starts (r24 is 0) */      \
            "lds r24, %[run]+12\n\t"                                                 \
            "sts %[run], r24\n\t"                                                   \
            "lds r24, %[run]+9\n\t"                                              \
            "sts %[run]+2, r24\n\t"                                               \
            "lds r24, %[run]+10\n\t"                                            \
            "sts %[run]+3, r24\n\t"                                             \
            "lds r24, %[run]+11\n\t"                                              \
            "sts %[run]+4, r24\n\t"                                               \
            "ldi r24, 0\n\t"                                                         \
            "sts %[run]+5, r24\n\t"                                                  \
            "ldi r25, 1\n\t"                                                         \
            "lds r24, %[run]+13\n\t"                                                    \
            "tst r24\n\t"                                                            \
            "brne 15f\n\t"                                                           \
            "ldi r25, 0xFF\n\t"                                                      \
            DIR_DOWN                                                                 \
            "rjmp 16f\n\t"                                                           \
            "15:\n\t"                                                                \
            DIR_UP                                                                   \
            "16: sts %[run]+1, r25\n\t"                                                \
            "lds r30, %[run]+7\n\t" /* its first step, or soon */                      \
            "lds r31, %[run]+8\n\t"                                                  \
            "rjmp 5b\n\t"                                                            \
            "14:\n\t"                                                                \
            LOWER                                                                    \
            "brtc 7f\n\t"                                                            \
            "cbi %[probe], %[pbit]\n\t"                                              \
            "7: lds r24, %[ucsra]\n\t"  /* and a byte that came meanwhile */        \
            "sbrs r24, %[rxc]\n\t"                                                   \
            "rjmp 17f\n\t"                                                           \
            "call __vector_25\n\t"                                                   \
            "17: sei\n\t"  /* the restore with interrupts on: the UART's next */      \
            "pop r31\n\t"                                                            \
            "pop r30\n\t"                                                            \
            "pop r25\n\t"                                                            \
            RESTORE_R24_SREG                                                         \
            "reti\n\t"                                                               \
            "1:\n\t"                                                                 \
            RESTORE_R24_SREG                                                         \
            "jmp " #REST "\n\t"                                                      \
            :: [pinj] "n"(_SFR_MEM_ADDR(PINJ)), [pine] "I"(_SFR_IO_ADDR(PINE)),      \
               [pind] "I"(_SFR_IO_ADDR(PIND)), [run] "i"(&board::run_[J]),           \
               [pos] "i"(&board::position_[J]),                                      \
               [ocr] "n"(_SFR_MEM_ADDR(OCR)), [tcnt] "n"(_SFR_MEM_ADDR(TCNT1)),      \
               [soon] "I"(board::kSoonTicks), [probe] "I"(_SFR_IO_ADDR(PROBE_ISR_PORT)), \
               [pbit] "I"(PROBE_ISR_BIT), [port] "n"(PORT_ADDRESS), [bit] "I"(BIT),  \
               [mask] "n"(1 << (BIT)), [unmask] "n"(0xFF & ~(1 << (BIT))),           \
               [switches] "i"(&board::switches_), [ucsra] "n"(_SFR_MEM_ADDR(UCSR0A)),  \
               [rxc] "I"(RXC0),                                                      \
               [timsk] "n"(_SFR_MEM_ADDR(TIMSK1)), [quiet] "M"(0xFF & ~_BV(OCIE)),   \
               [dport] "n"(DIR_ADDRESS), [dbit] "I"(DIR_BIT), [dmask] "M"(1 << (DIR_BIT)), \
               [dunmask] "M"(0xFF & ~(1 << (DIR_BIT))));                             \
    }                                                                                \
    void REST()

// the channels by speed among Timer1's (the AVR serves a lower vector first): j4 (8,400
// steps/s at its top speed), j1, j3; j2 (4,200) on Timer2 (arm_j2), whose vector comes first,
// after the matches before its step are counted off
FAST_STEP_VECTOR(TIMER1_COMPA_vect, 3, __vector_step_j4, OCR1A, OCIE1A, RAISE_IO, LOWER_IO,
                 _SFR_IO_ADDR(J4_STEP_PORT), J4_STEP_BIT, DIR_UP_IO, DIR_DOWN_IO,
                 _SFR_IO_ADDR(J4_DIR_PORT), J4_DIR_BIT) {
    STEP_INTERRUPT(3, OCR1A, SET_OCR1A, TIMSK1, OCIE1A, J4_STEP_PORT, J4_STEP_BIT);
}
FAST_STEP_VECTOR(TIMER1_COMPB_vect, 0, __vector_step_j1, OCR1B, OCIE1B, RAISE_IO, LOWER_IO,
                 _SFR_IO_ADDR(J1_STEP_PORT), J1_STEP_BIT, DIR_UP_IO, DIR_DOWN_IO,
                 _SFR_IO_ADDR(J1_DIR_PORT), J1_DIR_BIT) {
    STEP_INTERRUPT(0, OCR1B, SET_OCR1B, TIMSK1, OCIE1B, J1_STEP_PORT, J1_STEP_BIT);
}
FAST_STEP_VECTOR(TIMER1_COMPC_vect, 2, __vector_step_j3, OCR1C, OCIE1C, RAISE_MEM, LOWER_MEM,
                 _SFR_MEM_ADDR(J3_STEP_PORT), J3_STEP_BIT, DIR_UP_MEM, DIR_DOWN_MEM,
                 _SFR_MEM_ADDR(J3_DIR_PORT), J3_DIR_BIT) {
    STEP_INTERRUPT(2, OCR1C, SET_OCR1C, TIMSK1, OCIE1C, J3_STEP_PORT, J3_STEP_BIT);
}
STEP_VECTOR(TIMER2_COMPA_vect, 1, __vector_step_j2, SKIP_WRAPS, RAISE_IO,
            _SFR_IO_ADDR(J2_STEP_PORT), J2_STEP_BIT) {
    STEP_INTERRUPT(1, board::j2_at_, board::arm_j2, TIMSK2, OCIE2A, J2_STEP_PORT, J2_STEP_BIT);
}
// the main loop's alarm: the next segment is due to be planned (waking it from its sleep)
EMPTY_INTERRUPT(TIMER5_COMPA_vect);
