#include "stepper.h"

#include <avr/interrupt.h>
#include <util/atomic.h>

#include "pins.h"

namespace board {

namespace {

constexpr uint16_t kTop = F_CPU / kStepHz - 1;  // Timer1 counts at F_CPU: 999 for 16 kHz
// a step pulse's high time: 2 us (A4988 needs 1 us, DRV8825 1.9 us, TMC2209 0.1 us)
constexpr uint8_t kPulseCycles = F_CPU / 500000;

volatile int32_t position_[4];  // counts, written by the interrupt only
volatile int32_t goal_[4];
volatile uint16_t rate_[4];     // steps per interrupt, 0.16 fixed point
uint16_t phase_[4];             // the interrupt's own
volatile bool halted_ = false;  // an e-stop latched until the controller leaves ESTOP
volatile uint8_t limits_ = 0;   // the switches that stopped the steps (protocol bits)
uint8_t switches_ = 0;          // the switch pins at the last interrupt (the interrupt's own)
// (rate_ and the goals change only under ATOMIC_BLOCK: the interrupt may read them plainly)

inline void set(volatile uint8_t& port, uint8_t bit, bool high) {
    if (high) port |= static_cast<uint8_t>(1u << bit); else port &= static_cast<uint8_t>(~(1u << bit));
}

}  // namespace

void stepper_begin(const int32_t start[4]) {
    for (uint8_t j = 0; j < 4; ++j) position_[j] = goal_[j] = start[j];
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
    TCCR1A = 0;
    TCCR1B = _BV(WGM12) | _BV(CS10);  // CTC on OCR1A, no prescaler
    OCR1A = kTop;
    TCNT1 = 0;
    TIMSK1 |= _BV(OCIE1A);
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

void stepper_goal(const int32_t goal[4], uint32_t period_us) {
    if (halted_ || limits_) return;  // (checked again where the goals are written)
    // interrupts in the period; the rate covers the distance in them (or saturates at one
    // step per interrupt, and the goal is reached in later periods)
    uint32_t ticks = period_us * (kStepHz / 1000) / 1000;
    if (ticks == 0) ticks = 1;
    uint16_t per_count = static_cast<uint16_t>(65535 / ticks);  // phase per step, one divide
    int32_t position[4];
    stepper_position(position);
    uint16_t rate[4];
    for (uint8_t j = 0; j < 4; ++j) {
        int32_t d = goal[j] - position[j];
        uint32_t distance = static_cast<uint32_t>(d < 0 ? -d : d);
        rate[j] = distance >= ticks ? 0xFFFF : static_cast<uint16_t>(distance * per_count);
    }
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        if (halted_ || limits_) return;  // an e-stop or a switch came while this was worked out
        for (uint8_t j = 0; j < 4; ++j) {
            goal_[j] = goal[j];
            rate_[j] = rate[j];
        }
    }
}

void stepper_halt() {
    ATOMIC_BLOCK(ATOMIC_RESTORESTATE) {
        halted_ = true;
        for (uint8_t j = 0; j < 4; ++j) {
            goal_[j] = position_[j];
            rate_[j] = 0;
        }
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

}  // namespace board

// One joint's share of an interrupt: advance its phase; on a carry, set the direction and
// mark the step toward the goal in that port's pulse mask. (At the full rate, 0xFFFF, the
// phase carries on every interrupt but the first.)
#define STEP_JOINT(J, MASK, STEP_BIT, DIR_PORT, DIR_BIT)                                \
    do {                                                                              \
        uint16_t before = phase_[J];                                                  \
        phase_[J] = before + rate_[J];                                                \
        if (phase_[J] < before) {                                                     \
            int32_t p = position_[J], g = goal_[J];                                   \
            if (p < g) {                                                              \
                DIR_PORT |= _BV(DIR_BIT);                                             \
                MASK |= _BV(STEP_BIT);                                                \
                position_[J] = p + 1;                                                 \
            } else if (p > g) {                                                       \
                DIR_PORT &= static_cast<uint8_t>(~_BV(DIR_BIT));                      \
                MASK |= _BV(STEP_BIT);                                                \
                position_[J] = p - 1;                                                 \
            }                                                                         \
        }                                                                             \
    } while (0)

// The four limit switches' pins in one byte (they share no bit): j1 PE5, j2 PJ1, j3 PD3,
// j4 PE4, high when a switch is open (tripped, or a broken wire).
#define SWITCH_PINS() static_cast<uint8_t>((PINE & 0x30) | (PINJ & 0x02) | (PIND & 0x08))

// Interrupts on from its first instruction (ISR_NOBLOCK, as GRBL's stepper interrupt enables
// them early): the UART's receive interrupt must read a byte within two byte times (20 us,
// 320 cycles at 1,000,000 baud) of its arrival or the UART overruns, and this interrupt's
// ~316 cycles with the receive interrupt's own entry overran it: the simulated UART, given
// the ATmega2560's 2-byte FIFO, lost the first heartbeat a host sent. Nothing it shares is
// written by an interrupt that may nest in it but the e-stop's halt (Timer3's watch), which
// it may then follow by the one step in flight. It masks its own compare while it runs (as
// GRBL's does): with both UART directions at the line's rate, the interrupts nested in it
// stretched it past its 1,000-cycle period, it nested in itself, and two pulses on one pin
// merged into one edge: j3's driver made 3 steps fewer than the firmware counted in the
// seed's first move (tests/test_lockstep.py, on the simulated chip). A compare that comes
// while it is masked runs as soon as it ends.
ISR(TIMER1_COMPA_vect, ISR_NOBLOCK) {
    using namespace board;
    TIMSK1 &= static_cast<uint8_t>(~_BV(OCIE1A));  // within ~40 cycles of the compare
    PROBE_ISR_PORT |= _BV(PROBE_ISR_BIT);
    uint8_t pins = SWITCH_PINS();
    uint8_t tripped = static_cast<uint8_t>(pins & ~switches_);
    switches_ = pins;
    if (tripped) {  // a hard limit, as GRBL's: no joint steps again until the controller
        for (uint8_t j = 0; j < 4; ++j) {  // has taken it (the drivers keep holding)
            goal_[j] = position_[j];
            rate_[j] = 0;
        }
        limits_ |= static_cast<uint8_t>(((tripped & 0x20) ? 0x04 : 0) |
                                        ((tripped & 0x02) ? 0x08 : 0) |
                                        ((tripped & 0x08) ? 0x10 : 0) |
                                        ((tripped & 0x10) ? 0x20 : 0));
    }
    uint8_t f = 0, l = 0, a = 0;  // the step pins to pulse, by port
    STEP_JOINT(0, f, J1_STEP_BIT, J1_DIR_PORT, J1_DIR_BIT);
    STEP_JOINT(1, f, J2_STEP_BIT, J2_DIR_PORT, J2_DIR_BIT);
    STEP_JOINT(2, l, J3_STEP_BIT, J3_DIR_PORT, J3_DIR_BIT);
    STEP_JOINT(3, a, J4_STEP_BIT, J4_DIR_PORT, J4_DIR_BIT);
    if (f | l | a) {  // the directions settled above (>= 200 ns before the edge)
        J1_STEP_PORT |= f;
        J3_STEP_PORT |= l;
        J4_STEP_PORT |= a;
        __builtin_avr_delay_cycles(kPulseCycles);  // the drivers' minimum high time
        J1_STEP_PORT &= static_cast<uint8_t>(~f);
        J3_STEP_PORT &= static_cast<uint8_t>(~l);
        J4_STEP_PORT &= static_cast<uint8_t>(~a);
    }
    PROBE_ISR_PORT &= static_cast<uint8_t>(~_BV(PROBE_ISR_BIT));
    cli();  // unmasked with interrupts off: the return enables them (no nesting in between)
    TIMSK1 |= _BV(OCIE1A);
}
