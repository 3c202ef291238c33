// The board layer: the Arduino core's setup() and loop() around the portable controller
// (core/). The main loop reads the UART, answers every intact frame, runs the control period
// every board::kSegmentUs (planning the step generators' next segment), sends STATE at the
// configured rate, reads the inputs and drives the outputs; the step interrupts
// (stepper.cpp) make the pulses. An ESTOP halts the steppers in
// the receive interrupt as its last byte arrives (uart.cpp); the loop latches it in the
// controller and acknowledges it when it decodes the frame.
#include <Arduino.h>
#include <avr/sleep.h>
#include <avr/wdt.h>
#include <string.h>

#include "../core/controller.h"
#include "../core/framing.h"
#include "../core/messages.h"
#include "pins.h"
#include "sensors.h"
#include "stepper.h"
#include "uart.h"

using namespace armtwin;

// The hardware watchdog: a main loop that stops passing (a hang, a runaway) resets the chip,
// whose pins then float and whose setup() powers the drives down (BOOT); the twin sees the
// controller restart. 250 ms (256 on its 128 kHz oscillator): a pass takes ~2 ms at most
// (a control period, a STATE, a receive budget), but a flood of garbage at the line's full
// rate leaves the loop only what the interrupts do not take, and passes of 17 ms were
// measured then (32 ms before the receive interrupt only buffered; firmware/README.md):
// 30 ms reset the chip in a flood, which a hostile wire must never do. Meanwhile the step
// interrupts run on only to the end of the segments planned (two control periods of motion
// at most) and the receive interrupt's e-stop still works.
constexpr uint8_t kWatchdog = WDTO_250MS;

// A watchdog reset leaves the watchdog on at its shortest timeout (15 ms): it is off before
// the C runtime clears the RAM, and on again at the end of setup() (avr-libc's advice).
// MCUSR says why the chip reset (power-on, external, brown-out, watchdog); it is kept for
// STATUS before it is cleared, in a variable the C runtime does not zero.
uint8_t reset_cause __attribute__((section(".noinit")));
extern "C" void watchdog_off_at_reset() __attribute__((naked, used, section(".init3")));
extern "C" void watchdog_off_at_reset() {
    reset_cause = MCUSR;
    MCUSR = 0;
    wdt_disable();
}

namespace {

// the control period (PID, slew, the next segment's goals) runs every board::kSegmentUs,
// 250 Hz: its software floats take ~15,000 cycles (tests/bench/bench_firmware.py)

Controller instance(0);  // powered up at 0 us of the chip's clock (micros())
Controller* const controller = &instance;
Decoder decoder;
Frame frame;
Message message;
// the output pins' levels as drive_outputs() last set them (STATE's outputs: protocol bits)
const uint8_t kOutDrives = 0x01, kOutBrakesReleased = 0x02, kOutPump = 0x04, kOutBelt = 0x08,
              kOutBeltFlush = 0x10;
uint8_t outputs = 0;
uint16_t tx_seq[3];  // STATE, ACK, STATUS: each type numbered on its own (losses: gaps)
uint32_t next_state_us, next_status_us;
constexpr uint32_t kStatusUs = 1000000;  // STATUS once a second
uint8_t wire[kMaxFrame];

// The work probe (pins.h) up or down.
inline void working(bool on) {
    if (on) PROBE_WORK_PORT |= _BV(PROBE_WORK_BIT);
    else PROBE_WORK_PORT &= static_cast<uint8_t>(~_BV(PROBE_WORK_BIT));
}

// Append a value's bytes (little-endian, as the wire and the AVR) at `at`.
template <typename T>
void put(uint8_t*& at, T value) {
    memcpy(at, &value, sizeof value);
    at += sizeof value;
}

// Frame `body` (its first `n` bytes: type, seq, length, payload) and queue it if the
// transmit buffer has room for all of it (never block the loop: a frame that does not fit
// is lost, and shows as a gap in its type's sequence numbers).
void send(uint8_t* body, uint8_t* end) {
    board::uart_write(wire, encode_body(body, static_cast<size_t>(end - body), wire));
}

// An ACK ("BHB": the frame's type, its seq, the result), packed as STATE is.
void ack(uint8_t kind, uint16_t seq, AckResult result) {
    uint8_t body[kHeader + 4 + kCrc];
    uint8_t* at = body;
    put(at, static_cast<uint8_t>(ACK));
    put(at, ++tx_seq[1]);
    put(at, static_cast<uint8_t>(4));
    put(at, kind);
    put(at, seq);
    put(at, static_cast<uint8_t>(result));
    send(body, at);
}

// STATE, packed field by field into the frame's body ("I4i4fffBBBHBB", as messages.cpp's
// layout): the generic encoder's Message and copies cost ~12,000 cycles more a frame.
void send_state(uint32_t now_us) {
    uint8_t body[kHeader + 51 + kCrc];
    int32_t counts[kJoints];
    board::stepper_position(counts);
    uint8_t* at = body;
    put(at, static_cast<uint8_t>(STATE));
    put(at, ++tx_seq[0]);
    put(at, static_cast<uint8_t>(51));
    put(at, now_us);
    for (int j = 0; j < kJoints; ++j) put(at, controller->joint_count(j, counts[j]));
    for (int j = 0; j < kJoints; ++j) put(at, controller->velocity(j));  // no encoders: the
    put(at, board::vacuum_kpa());                                          // step rates
    put(at, board::force_n());
    put(at, board::inputs());
    put(at, static_cast<uint8_t>(controller->state));
    put(at, static_cast<uint8_t>(controller->fault));
    put(at, controller->last_setpoint);
    put(at, controller->homed);
    put(at, outputs);
    send(body, at);
}

// STATUS ("BHHHHH"): why the chip last reset, and what its receiver lost since.
void send_status() {
    uint8_t body[kHeader + 11 + kCrc];
    board::UartLosses lost = board::uart_losses();
    uint8_t* at = body;
    put(at, static_cast<uint8_t>(STATUS));
    put(at, ++tx_seq[2]);
    put(at, static_cast<uint8_t>(11));
    put(at, reset_cause);
    put(at, lost.overruns);
    put(at, lost.framing);
    put(at, lost.dropped);
    put(at, static_cast<uint16_t>(decoder.stats.crc_errors));
    put(at, static_cast<uint16_t>(decoder.stats.malformed));
    send(body, at);
}

void drive_outputs() {
    State s = controller->state;
    board::stepper_enable(controller->drives, !controller->brake);
    digitalWrite(kPinPump, controller->suction ? HIGH : LOW);
    digitalWrite(kPinValve, controller->suction ? LOW : HIGH);  // vent when released
    uint8_t belt = s != BOOT && s != ESTOPPED ? controller->belt : 0;  // category 0: no belt
    digitalWrite(kPinBelt, belt != 0 ? HIGH : LOW);
    digitalWrite(kPinBeltFlush, belt == 2 ? HIGH : LOW);
    outputs = static_cast<uint8_t>((controller->drives ? kOutDrives : 0)
                                   | (!controller->brake ? kOutBrakesReleased : 0)
                                   | (controller->suction ? kOutPump : 0)
                                   | (belt != 0 ? kOutBelt : 0) | (belt == 2 ? kOutBeltFlush : 0));
}

void receive(uint32_t now_us) {
    int budget = 256;  // bytes per pass: a flood never holds the control period up long
    uint8_t byte;
    bool any = false;
    while (budget-- > 0 && board::uart_read(byte)) {
        if (!any) working(any = true);
        if (!decoder.feed(byte, frame)) continue;
        if (decode(frame.kind, frame.payload, frame.length, message) != Refusal::NONE) {
            continue;  // intact but unreadable: counted by the host's missing ack
        }
        AckResult result = controller->handle(message, frame.seq, now_us);
        if (message.kind == ESTOP) {  // category 0 now (if the receive interrupt's e-stop
            board::stepper_halt();    // watch has not already), not at the next period
            drive_outputs();
        }
        ack(frame.kind, frame.seq, result);
    }
    if (any) working(false);
}

void control(uint32_t now_us) {
    PROBE_CONTROL_PORT |= _BV(PROBE_CONTROL_BIT);
    int32_t counts[kJoints], goal[kJoints];
    // a switch the step interrupt stopped on is an input even if it has closed again since;
    // read before the counts, so they are where the joints stopped
    uint8_t limits = board::stepper_limits();
    uint8_t inputs = board::inputs() | limits;
    // from where the steps planned will have taken the joints; but with a switch open (which
    // the step interrupts may not have met yet) from where they are, so that a hard limit
    // stops the controller there and not where the dropped plan would have gone
    if (inputs & LIMITS) board::stepper_position(counts);
    else board::stepper_planned(counts);
    // its time step the segment's: however late the loop takes a period, the segment it
    // plans lasts kSegmentUs (a period 2 ms late made one 50 % faster)
    controller->tick(now_us, counts, inputs, nullptr, board::kSegmentUs);
    if (limits) board::stepper_clear_limits(limits);  // taken: the controller holds there
    if (controller->state == ESTOPPED || controller->state == BOOT) {
        board::stepper_halt();
    } else if (board::stepper_halted()) {
        // out of ESTOP (reset) or never in it; an e-stop the receive interrupt caught but
        // the loop has not decoded yet keeps the steppers halted
        board::stepper_release(board::uart_estop_pending);
    }
    // the next segment's goals: the controller's continuous positions, in 1/256 counts
    for (int j = 0; j < kJoints; ++j) goal[j] = lrintf(ldexpf(controller->position(j), 8));
    board::stepper_segment(goal);  // (ignored while halted: the schedule runs on)
    drive_outputs();
    PROBE_CONTROL_PORT &= static_cast<uint8_t>(~_BV(PROBE_CONTROL_BIT));
}

// Sleep until the next interrupt unless the receive interrupt left work (a byte, an e-stop).
// Idle mode: the timers and the UART run on; the step generator's alarm wakes the loop for
// each control period, Timer0's overflow (millis) at least every 1.024 ms. Interrupts stay
// off from the check to SLEEP (the instruction after SEI runs before any interrupt), so a
// byte that comes after the check wakes the sleep.
void idle() {
    cli();
    if (board::uart_work_waiting()) {
        sei();
        return;
    }
    sleep_enable();
    sei();
    sleep_cpu();
    sleep_disable();
}

}  // namespace

void setup() {
    set_sleep_mode(SLEEP_MODE_IDLE);
    pinMode(kPinPump, OUTPUT);
    pinMode(kPinValve, OUTPUT);
    pinMode(kPinBelt, OUTPUT);
    pinMode(kPinBeltFlush, OUTPUT);
    board::sensors_begin();
    int32_t park[kJoints];
    for (int j = 0; j < kJoints; ++j) park[j] = static_cast<int32_t>(lrintf(kParkPose[j] * kCountsPerRad));
    board::stepper_begin(park);
    drive_outputs();
    board::uart_begin();
    next_state_us = next_status_us = micros();
    wdt_enable(kWatchdog);
}

void loop() {
    wdt_reset();
    PROBE_LOOP_PORT ^= _BV(PROBE_LOOP_BIT);
    uint32_t now = micros();
    if (board::uart_take_estop()) {  // the receive interrupt halted the steppers on an ESTOP:
        Message stop{};              // latch it now (its frame is acknowledged when decoded)
        stop.kind = ESTOP;
        controller->handle(stop, 0, now);
        drive_outputs();
    }
    receive(now);
    board::sensors_poll();
    if (board::stepper_due()) {  // a segment ahead of the step generators (stepper.h)
        working(true);
        control(now);
        working(false);
    }
    if (static_cast<int32_t>(now - next_state_us) >= 0) {
        working(true);
        uint32_t period = 1000000UL / controller->settings.feedback_hz;
        next_state_us += period;
        if (static_cast<int32_t>(now - next_state_us) > 0) next_state_us = now + period;
        send_state(now);
        working(false);
    }
    if (static_cast<int32_t>(now - next_status_us) >= 0) {
        next_status_us += kStatusUs;
        send_status();
    }
    idle();
}
