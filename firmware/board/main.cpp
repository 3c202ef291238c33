// The board layer: the Arduino core's setup() and loop() around the portable controller
// (core/). The main loop reads the UART, answers every intact frame (an e-stop is applied the
// moment its frame decodes, ahead of anything queued), runs the control period every
// kControlUs, sends STATE at the configured rate, reads the inputs and drives the outputs;
// the step interrupt (stepper.cpp) makes the pulses.
#include <Arduino.h>

#include "../core/controller.h"
#include "../core/framing.h"
#include "../core/messages.h"
#include "pins.h"
#include "sensors.h"
#include "stepper.h"

using namespace armtwin;

namespace {

constexpr uint32_t kBaud = 1000000;
constexpr uint32_t kControlUs = 1000;  // the control period (PID, slew, step goals)

Controller instance(0);  // powered up at 0 us of the chip's clock (micros())
Controller* const controller = &instance;
Decoder decoder;
Frame frame;
Message message;
uint16_t tx_seq[3];  // STATE, ACK, PART: each type numbered on its own (losses show as gaps)
uint32_t next_control_us, next_state_us;
uint8_t wire[kMaxFrame];
uint32_t tx_full = 0;  // frames not sent: the UART's buffer had no room

// Send a message if the transmit buffer has room for all of it (never block the loop).
void send(const Message& m, uint8_t slot) {
    Frame out;
    out.kind = m.kind;
    out.length = static_cast<uint8_t>(encode(m, out.payload));
    out.seq = ++tx_seq[slot];
    size_t n = encode_frame(out, wire);
    if (static_cast<size_t>(Serial.availableForWrite()) < n) {
        ++tx_full;
        return;
    }
    Serial.write(wire, n);
}

void ack(uint8_t kind, uint16_t seq, AckResult result) {
    Message m{};
    m.kind = ACK;
    m.count = 3;
    m.fields[0].i = kind;
    m.fields[1].i = seq;
    m.fields[2].i = result;
    send(m, 1);
}

void send_state(uint32_t now_us) {
    int32_t counts[kJoints];
    board::stepper_position(counts);
    Message m{};
    m.kind = STATE;
    m.count = 15;
    m.fields[0].i = now_us;
    for (int j = 0; j < kJoints; ++j) {
        m.fields[1 + j].i = counts[j];
        m.fields[5 + j].f = controller->rate[j];  // no encoders: the commanded step rate
    }
    m.fields[9].f = board::vacuum_kpa();
    m.fields[10].f = board::force_n();
    m.fields[11].i = board::inputs();
    m.fields[12].i = controller->state;
    m.fields[13].i = controller->fault;
    m.fields[14].i = controller->last_setpoint;
    send(m, 0);
}

void drive_outputs() {
    State s = controller->state;
    bool powered = s != BOOT && s != ESTOPPED;  // category 0: the drives lose power
    board::stepper_enable(powered);
    digitalWrite(kPinPump, controller->suction ? HIGH : LOW);
    digitalWrite(kPinValve, controller->suction ? LOW : HIGH);  // vent when released
    uint8_t belt = powered ? controller->belt : 0;
    digitalWrite(kPinBelt, belt != 0 ? HIGH : LOW);
    digitalWrite(kPinBeltFlush, belt == 2 ? HIGH : LOW);
}

void receive(uint32_t now_us) {
    int budget = 64;  // bytes per pass: the control period is never held up by a flood
    while (budget-- > 0 && Serial.available() > 0) {
        if (!decoder.feed(static_cast<uint8_t>(Serial.read()), frame)) continue;
        if (decode(frame.kind, frame.payload, frame.length, message) != Refusal::NONE) {
            continue;  // intact but unreadable: counted by the host's missing ack
        }
        AckResult result = controller->handle(message, frame.seq, now_us);
        if (message.kind == ESTOP) {  // category 0 now, not at the next control period
            board::stepper_halt();
            drive_outputs();
        }
        ack(frame.kind, frame.seq, result);
    }
}

void control(uint32_t now_us) {
    int32_t counts[kJoints], goal[kJoints];
    board::stepper_position(counts);
    controller->tick(now_us, counts, board::inputs(), goal);
    if (controller->state == ESTOPPED || controller->state == BOOT) {
        board::stepper_halt();
    } else {
        board::stepper_goal(goal, kControlUs);
    }
    drive_outputs();
}

}  // namespace

void setup() {
    pinMode(kPinPump, OUTPUT);
    pinMode(kPinValve, OUTPUT);
    pinMode(kPinBelt, OUTPUT);
    pinMode(kPinBeltFlush, OUTPUT);
    board::sensors_begin();
    int32_t park[kJoints];
    for (int j = 0; j < kJoints; ++j) park[j] = static_cast<int32_t>(lrintf(kParkPose[j] * kCountsPerRad));
    board::stepper_begin(park);
    drive_outputs();
    Serial.begin(kBaud);
    next_control_us = next_state_us = micros();
}

void loop() {
    PROBE_LOOP_PORT ^= _BV(PROBE_LOOP_BIT);
    uint32_t now = micros();
    receive(now);
    board::sensors_poll();
    if (static_cast<int32_t>(now - next_control_us) >= 0) {
        next_control_us += kControlUs;
        if (static_cast<int32_t>(now - next_control_us) > 0) next_control_us = now + kControlUs;
        control(now);
    }
    if (static_cast<int32_t>(now - next_state_us) >= 0) {
        uint32_t period = 1000000UL / controller->settings.feedback_hz;
        next_state_us += period;
        if (static_cast<int32_t>(now - next_state_us) > 0) next_state_us = now + period;
        send_state(now);
    }
}
