#include "sensors.h"

#include <Arduino.h>

#include "pins.h"

namespace board {

namespace {

uint16_t raw_[2] = {0, 0};           // the last reading of each channel, 0..1023
uint8_t channel_ = 0;                // 0: vacuum, 1: force

void start(uint8_t adc) {
    ADMUX = _BV(REFS0) | (adc & 0x07);  // AVcc reference, ADC0..7
    ADCSRB &= static_cast<uint8_t>(~_BV(MUX5));
    ADCSRA |= _BV(ADSC);
}

// the transfer functions (sensors.h) folded into one multiply and one add per reading
constexpr float kKpaPerCount = 1.0f / (1023.0f * kVacuumSlope);
constexpr float kKpaAtZero = -kVacuumOffset / kVacuumSlope;
constexpr float kNewtonPerCount = 5.0f / (1023.0f * kForceVoltsPerN);
constexpr float kNewtonAtZero = -kForceZeroV / kForceVoltsPerN;

}  // namespace

void sensors_begin() {
    for (uint8_t pin : kPinLimit) pinMode(pin, INPUT_PULLUP);
    pinMode(kPinEstop, INPUT_PULLUP);
    pinMode(kPinBarrier, INPUT);
    ADCSRA = _BV(ADEN) | _BV(ADPS2) | _BV(ADPS1) | _BV(ADPS0);  // 125 kHz: 104 us a reading
    start(kAdcVacuum);
}

void sensors_poll() {
    if (ADCSRA & _BV(ADSC)) return;  // converting
    raw_[channel_] = ADC;
    channel_ ^= 1;
    start(channel_ == 0 ? kAdcVacuum : kAdcForce);
}

float vacuum_kpa() { return raw_[0] * kKpaPerCount + kKpaAtZero; }

float force_n() {
    float f = raw_[1] * kNewtonPerCount + kNewtonAtZero;
    return f < 0.0f ? 0.0f : f;
}

uint8_t inputs() {  // the pins read directly (pins.h), not through digitalRead's tables
    uint8_t bits = 0;
    if (PINL & _BV(6)) bits |= 0x01;  // D43: the light barrier
    if (PING & _BV(0)) bits |= 0x02;  // D41: the e-stop button
    if (PINE & _BV(5)) bits |= 0x04;  // D3: j1's limit
    if (PINJ & _BV(1)) bits |= 0x08;  // D14: j2's
    if (PIND & _BV(3)) bits |= 0x10;  // D18: j3's
    if (PINE & _BV(4)) bits |= 0x20;  // D2: j4's
    return bits;
}

}  // namespace board
