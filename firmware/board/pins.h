// The RAMPS 1.4 shield on an Arduino Mega 2560: which AVR port and bit each signal is on
// (the Arduino pin number in the comment; firmware/README.md has the wiring table). Step,
// direction and enable pins are written by port and bit, not digitalWrite (~4 cycles, not
// ~60: the step interrupt writes up to eight of them 16,000 times a second).
#pragma once

#include <avr/io.h>

// j1..j4 on the X, Y, Z and E0 driver sockets. Enable is active low (A4988, DRV8825, TMC2209).
#define J1_STEP_PORT PORTF  // D54 (A0)
#define J1_STEP_BIT 0
#define J1_DIR_PORT PORTF   // D55 (A1)
#define J1_DIR_BIT 1
#define J1_EN_PORT PORTD    // D38
#define J1_EN_BIT 7
#define J2_STEP_PORT PORTF  // D60 (A6)
#define J2_STEP_BIT 6
#define J2_DIR_PORT PORTF   // D61 (A7)
#define J2_DIR_BIT 7
#define J2_EN_PORT PORTF    // D56 (A2)
#define J2_EN_BIT 2
#define J3_STEP_PORT PORTL  // D46
#define J3_STEP_BIT 3
#define J3_DIR_PORT PORTL   // D48
#define J3_DIR_BIT 1
#define J3_EN_PORT PORTK    // D62 (A8)
#define J3_EN_BIT 0
#define J4_STEP_PORT PORTA  // D26
#define J4_STEP_BIT 4
#define J4_DIR_PORT PORTA   // D28
#define J4_DIR_BIT 6
#define J4_EN_PORT PORTA    // D24
#define J4_EN_BIT 2
// The holding brakes' output, D6 (PH3, servo header): high powers the brakes' relay or MOSFET
// and so their coils (released); low, or floating after a reset (the module's pull-down),
// lets their springs engage them. Written with the enable pins, by port and bit.
#define BRAKE_PORT PORTH
#define BRAKE_DDR DDRH
#define BRAKE_BIT 3

// Arduino pin numbers of the rest (pinMode/digitalRead/digitalWrite are fast enough there).
constexpr uint8_t kPinLimit[4] = {3, 14, 18, 2};  // X_MIN, Y_MIN, Z_MIN, X_MAX endstops
constexpr uint8_t kPinEstop = 41;                  // AUX-4 D41 (PG0): the e-stop button's NC contact
constexpr uint8_t kPinBarrier = 43;                // AUX-4 D43 (PL6): the light barrier
constexpr uint8_t kPinPump = 10;                   // D10 MOSFET (heater 0): the vacuum pump
constexpr uint8_t kPinValve = 9;                   // D9 MOSFET (fan): the vent valve
constexpr uint8_t kPinBelt = 8;                    // D8 MOSFET (bed): the conveyor motor
constexpr uint8_t kPinBeltFlush = 5;               // D5 (servo header): the flush gate relay
constexpr uint8_t kAdcVacuum = 3;                  // A3 (AUX-1): the vacuum gauge sensor
constexpr uint8_t kAdcForce = 4;                   // A4 (AUX-1): the load cell amplifier

// Timing probes for the benchmark (a scope on the real board, simavr's pin watch here):
// high while the step interrupt runs (D13, the LED), while a UART interrupt runs (D52),
// while a control period runs (D12) and
// while the main loop works (D53: bytes, a control period or a STATE; the CPU's load is this
// plus the interrupts outside it), toggled once per main loop pass (D11).
#define PROBE_ISR_PORT PORTB
#define PROBE_ISR_BIT 7
#define PROBE_CONTROL_PORT PORTB
#define PROBE_CONTROL_BIT 6
#define PROBE_UART_PORT PORTB
#define PROBE_UART_BIT 1
#define PROBE_WORK_PORT PORTB
#define PROBE_WORK_BIT 0
#define PROBE_LOOP_PORT PORTB
#define PROBE_LOOP_BIT 5
// high while the e-stop watch (Timer3's compare interrupt) runs: D51 (PB2, AUX-3's MOSI)
#define PROBE_WATCH_PORT PORTB
#define PROBE_WATCH_BIT 2
