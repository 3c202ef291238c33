// The step generator: one Timer1 compare interrupt at kStepHz drives all four drivers. Each
// control period the main loop hands it a goal per joint (counts) and the rate that reaches
// it within the period; a 16-bit phase accumulator per joint (a DDA, as GRBL's) spreads the
// steps evenly, at most one per joint per interrupt, and never passes the goal.
#pragma once

#include <stdint.h>

namespace board {

constexpr uint32_t kStepHz = 16000;  // interrupts per second: the fastest step rate per joint

// Start with the step generators at `start` (counts), the drivers off.
void stepper_begin(const int32_t start[4]);
// The goals (counts) for the next `period_us` microseconds.
void stepper_goal(const int32_t goal[4], uint32_t period_us);
// Stop stepping at once, cut the drivers' power and engage the brakes (e-stop; safe in an
// interrupt): the goals
// become where each joint is, and goals and enabling are ignored until stepper_release().
void stepper_halt();
// End a halt unless `still_stopped()` (asked with interrupts off, so an e-stop that arrives
// meanwhile is never released).
void stepper_release(bool (*still_stopped)());
bool stepper_halted();
// The limit switches the step interrupt stopped on (the protocol's LIMIT bits; 0: none).
// Each interrupt reads the four switch pins before it steps: a switch that trips (opens)
// stops every joint's step generation there and then, the drivers still powered (holding),
// and goals are ignored until those bits are cleared (the controller has taken them). A
// switch that stays tripped does not stop again: the joint can be driven off it.
uint8_t stepper_limits();
void stepper_clear_limits(uint8_t taken);
// Where the step generators are, counts (what the drivers were told).
void stepper_position(int32_t out[4]);
// Drivers powered (holding torque) or free; the brakes released (only with the drivers on).
void stepper_enable(bool on, bool release);

}  // namespace board
