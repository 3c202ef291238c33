// The cell's inputs: the vacuum gauge and the load cell on the ADC (read without blocking,
// one conversion at a time), the limit switches, the e-stop button and the light barrier.
#pragma once

#include <stdint.h>

namespace board {

// Vacuum gauge sensor (MPXV6115V class): Vout = Vs (0.007652 P + 0.92), P in kPa, gauge
// (-115..0: 0.2 V at -115 kPa, 4.6 V at ambient). Load cell amplifier: 0.5 V + 0.1 V/N.
constexpr float kVacuumSlope = 0.007652f, kVacuumOffset = 0.92f;
constexpr float kForceZeroV = 0.5f, kForceVoltsPerN = 0.1f;

void sensors_begin();
// Advance the ADC: take a finished conversion and start the next channel's.
void sensors_poll();
float vacuum_kpa();
float force_n();
// The protocol's input bits: PART_PRESENT, ESTOP_BUTTON, LIMIT_J1..J4 (a switch reads high
// when it opens: NC contacts to ground with pull-ups, so a broken wire reads as tripped).
uint8_t inputs();

}  // namespace board
