#include "sensors.h"

#include <Arduino.h>

#include "pins.h"

namespace board {

namespace {

volatile uint16_t raw_[2] = {0, 0};  // the last reading of each channel, 0..1023
uint8_t channel_ = 0;                // 0: vacuum, 1: force

void start(uint8_t adc) {
    ADMUX = _BV(REFS0) | (adc & 0x07);  // AVcc reference, ADC0..7
    ADCSRB &= static_cast<uint8_t>(~_BV(MUX5));
    ADCSRA |= _BV(ADSC);
}

float volts(uint16_t raw) { return raw * (5.0f / 1023.0f); }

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

float vacuum_kpa() { return (volts(raw_[0]) / 5.0f - kVacuumOffset) / kVacuumSlope; }

float force_n() {
    float f = (volts(raw_[1]) - kForceZeroV) / kForceVoltsPerN;
    return f < 0.0f ? 0.0f : f;
}

uint8_t inputs() {
    uint8_t bits = 0;
    if (digitalRead(kPinBarrier) == HIGH) bits |= 0x01;
    if (digitalRead(kPinEstop) == HIGH) bits |= 0x02;
    for (uint8_t j = 0; j < 4; ++j) {
        if (digitalRead(kPinLimit[j]) == HIGH) bits |= static_cast<uint8_t>(0x04 << j);
    }
    return bits;
}

}  // namespace board
