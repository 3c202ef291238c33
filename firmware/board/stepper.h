// The step generator: each joint's steps are timed by its own hardware compare channel (j4, j1
// and j3 on Timer1's A, B and C at 2 MHz, j2 on Timer2's at 500 kHz: the timers whose
// interrupts the AVR serves before the UART's), so a step comes when its time comes, not on
// a fixed grid. The main loop plans the motion in segments of kSegmentUs on one timeline,
// kLeadUs ahead (GRBL's segment buffer, as Klipper's steps are (interval, count) moves):
// per joint, where the controller's continuous position will be at the segment's end. A joint steps where that position, running at a constant rate
// through the segment, crosses each count's half-way point, so at a steady rate the steps
// are evenly spaced across segments too, and each segment ends on the count the controller
// rounded to: never past its goal (the soft limits hold).
#pragma once

#include <stdint.h>

namespace board {

// the control period: one segment of motion each, 250 Hz
constexpr uint32_t kSegmentUs = 4000;
// a segment's motion starts this long after the control period that planned it was due
// (the period's own cycles, up to ~1.7 ms with the interrupts in it, fit; one that comes
// later than that starts its segment from when it comes)
constexpr uint32_t kLeadUs = 3000;

// Start with the step generators at `start` (counts), the drivers off.
void stepper_begin(const int32_t start[4]);
// Time for the main loop to plan the next segment (the alarm that wakes the loop for it is
// set each segment).
bool stepper_due();
// The next segment: where each joint's continuous position will be at its end, in 1/256
// counts. Ignored while halted or on a tripped limit switch (the schedule runs on).
void stepper_segment(const int32_t goal[4]);
// Stop stepping at once, cut the drivers' power and engage the brakes (e-stop; safe in an
// interrupt): the steps planned are dropped, and segments and enabling are ignored until
// stepper_release().
void stepper_halt();
// End a halt unless `still_stopped()` (asked with interrupts off, so an e-stop that arrives
// meanwhile is never released).
void stepper_release(bool (*still_stopped)());
bool stepper_halted();
// The limit switches a step interrupt stopped on (the protocol's LIMIT bits; 0: none).
// Each joint's step interrupt reads the four switch pins before it steps: a switch that
// trips (opens) stops every joint's steps there and then, the drivers still powered
// (holding), and segments are ignored until those bits are cleared (the controller has taken
// them). A switch that stays tripped does not stop again: the joint can be driven off it.
uint8_t stepper_limits();
void stepper_clear_limits(uint8_t taken);
// Where the step generators are, counts (what the drivers were told).
void stepper_position(int32_t out[4]);
// Where they will be once the steps planned are made, counts: the position the control
// period works from (the steps made so far lag the plan by up to two segments; a halt or a
// switch drops the plan, and then it is where they are).
void stepper_planned(int32_t out[4]);
// Drivers powered (holding torque) or free; the brakes released (only with the drivers on).
void stepper_enable(bool on, bool release);

}  // namespace board
