#include "controller.h"

#include <math.h>
#include <string.h>

namespace armtwin {

namespace {
constexpr float kRadPerCount = 1.0f / kCountsPerRad;
constexpr float kDeadbandCounts = 1.0f;  // no hunting around the last count (as DEADBAND)

// A float's bits as an integer that orders as the floats do (finite values: the decoder
// refuses the rest). An AVR compares floats in software, ~45 cycles a call; this is ~10.
int32_t order(float v) {
    int32_t bits;
    memcpy(&bits, &v, sizeof bits);
    return bits >= 0 ? bits : INT32_MIN - bits;  // -0.0 and 0.0 both map to 0
}

float clamp(float v, float lo, float hi) {
    int32_t k = order(v);
    return k < order(lo) ? lo : (k > order(hi) ? hi : v);
}
}  // namespace

Controller::Controller(uint32_t now_us)
    : boot_us_(now_us), last_heard_us_(now_us), engaged_us_(now_us), moved_us_(now_us) {
    derive();
}

void Controller::derive() {
    uses_ki_ = uses_kd_ = 0;
    for (int j = 0; j < kJoints; ++j) {
        if (settings.ki[j] != 0.0f) uses_ki_ |= static_cast<uint8_t>(1 << j);
        if (settings.kd[j] != 0.0f) uses_kd_ |= static_cast<uint8_t>(1 << j);
        lower_[j] = settings.lower[j] * kCountsPerRad;
        upper_[j] = settings.upper[j] * kCountsPerRad;
        max_rate_[j] = settings.max_velocity[j] * kCountsPerRad;
        max_slew_[j] = settings.max_acceleration[j] * kCountsPerRad;
        low_steps_[j] = ceilf(lower_[j]);
        high_steps_[j] = floorf(upper_[j]);
        low_key_[j] = order(low_steps_[j]);
        high_key_[j] = order(high_steps_[j]);
        middle_[j] = 0.5f * (lower_[j] + upper_[j]);
        twice_slew_[j] = 2.0f * max_slew_[j];
        // where braking for a limit can begin: the stopping distance from the top speed, and
        // 50 ms at it (a period ahead, a late period included)
        float reach = max_rate_[j] * max_rate_[j] / twice_slew_[j] + max_rate_[j] * 0.05f;
        brake_high_key_[j] = order(high_steps_[j] - reach);
        brake_low_key_[j] = order(low_steps_[j] + reach);
    }
}

float Controller::velocity(int j) const { return rate_[j] * kRadPerCount; }

void Controller::estop(FaultCode why) {
    for (float r : rate_) {  // stopped dead from speed, a stepper may lose steps
        if (order(r) != 0) homed = 0;
    }
    if (state == HOMING) homed = 0;
    state = ESTOPPED;  // the drives lose power at once, the brakes engage; the vacuum valve
    fault = why;       // is not a drive
    for (float& r : rate_) r = 0.0f;
    has_target_ = false;
    releasing_ = false;
    drives = false;
    brake = true;
    belt = 0;  // stopped, and still after the reset until asked again: a reset restarts
               // nothing (IEC 60204-1 9.2.5.4.2)
}

void Controller::fail(FaultCode why) {
    if (state == HOMING) homed = 0;
    if (state != ESTOPPED) {  // a controlled stop: decelerate at the limits, then the brakes
        state = FAULT;        // and the drives off (power())
        fault = why;
    }
    has_target_ = false;
    releasing_ = false;
    belt = 0;  // the belt stops with the arm (the watchdog's too: nobody watches the cell)
}

void Controller::enabled(uint32_t now_us) {
    state = ENABLED;
    releasing_ = false;
    brake = false;
    has_target_ = false;  // hold where the joints are until a setpoint arrives
    aligned_ = false;     // re-align the step generators with the encoders
    for (float& i : integral_) i = 0.0f;
    last_heard_us_ = now_us;
}

// Stop category 1 outside ENABLED: a joint still decelerating keeps its drive and its brake
// free; kSettleUs after every joint stopped the brakes engage, and kBrakeEngageUs later the
// drives lose power. ENABLE's release runs its own time (tick()).
void Controller::power(uint32_t now_us) {
    for (float r : rate_) {
        if (order(r) != 0) moved_us_ = now_us;
    }
    if (state == ENABLED || state == HOMING || releasing_) return;
    if (state == BOOT || state == ESTOPPED) {
        drives = false;
        brake = true;
        return;
    }
    if (now_us - moved_us_ < kSettleUs) return;
    if (!brake) {
        brake = true;
        engaged_us_ = now_us;
    }
    if (drives && now_us - engaged_us_ >= kBrakeEngageUs) drives = false;
}

// A limit switch tripped: stop category 0 for the step generators (they stop where the
// joints are, as the step interrupt already did on the board), the drives still holding;
// latched as FAULT LIMIT_SWITCH until RESET.
void Controller::hard_limit(const int32_t counts[kJoints]) {
    fail(LIMIT_SWITCH);
    homed = 0;  // GRBL's alarm: the steps stopped dead, and the switch may have been hit hard
    for (int j = 0; j < kJoints; ++j) {
        rate_[j] = 0.0f;
        steps_[j] = static_cast<float>(counts[j]);
    }
}

// The homing cycle's switch events: the joint being homed opening its switch ends its seek
// (back off) and its locate (the joint is at its limit: the counts are set from there).
// Returns the opened switches the cycle did not expect (a hard limit).
uint8_t Controller::home_switch(uint8_t opened, const int32_t at[kJoints]) {
    int j = kHomeOrder[home_index_];
    uint8_t bit = static_cast<uint8_t>(0x04 << j);
    if (!(opened & bit) || (phase_ != SEEK && phase_ != LOCATE)) return opened;
    rate_[j] = 0.0f;  // the step interrupts stopped it there
    steps_[j] = static_cast<float>(at[j]);
    if (phase_ == SEEK) {
        phase_ = CLEAR;
    } else {  // the first count past the limit, as the switch opened at
        float edge = (kHomeUpper >> j) & 1 ? high_steps_[j] + 1.0f : low_steps_[j] - 1.0f;
        origin_[j] += static_cast<int32_t>(edge) - at[j];
        homed |= static_cast<uint8_t>(1 << j);  // (in the STATE whose counts moved by it)
        steps_[j] = edge;
        float pulloff = kHomePulloff * kCountsPerRad;
        home_goal_ = (kHomeUpper >> j) & 1 ? edge - pulloff : edge + pulloff;
        phase_ = PULLOFF;
    }
    home_from_ = steps_[j];
    return static_cast<uint8_t>(opened & ~bit);
}

void Controller::home_next() {
    if (++home_index_ == kJoints) {  // every joint homed: ENABLED, holding where they are
        state = ENABLED;
        has_target_ = false;
        return;
    }
    phase_ = SEEK;
    home_from_ = steps_[kHomeOrder[home_index_]];
}

// The rate the cycle wants of joint j, the one it homes (counts/s; the soft limits do not
// apply: until its locate, where the joint is is not known).
float Controller::home_rate(int j, uint8_t limits) {
    float toward = (kHomeUpper >> j) & 1 ? 1.0f : -1.0f;
    float travel = fabsf(steps_[j] - home_from_);
    float back = kHomeBack * kCountsPerRad;
    switch (phase_) {
        case SEEK:
            if ((limits & (0x04 << j)) && (order(steps_[j]) > order(middle_[j])) == (toward > 0)) {
                phase_ = CLEAR;  // on the switch it seeks already (as far as it is known)
                home_from_ = steps_[j];
                return 0.0f;
            }
            if (travel > upper_[j] - lower_[j] + kHomeSearchMargin * kCountsPerRad) {
                fail(HOMING_FAILED);
                return 0.0f;
            }
            return toward * 0.5f * max_rate_[j];
        case CLEAR:
            if (limits & (0x04 << j)) return -toward * back;
            phase_ = BACK;  // closed: a pull-off further
            home_goal_ = steps_[j] - toward * kHomePulloff * kCountsPerRad;
            return -toward * back;
        case LOCATE:
            if (travel > (2.0f * kHomePulloff + kHomeSearchMargin) * kCountsPerRad) {
                fail(HOMING_FAILED);
                return 0.0f;
            }
            return toward * kHomeLocate * kCountsPerRad;
        default: {  // BACK, PULLOFF: to the goal, then the next phase
            float error = home_goal_ - steps_[j];
            if (fabsf(error) < kDeadbandCounts) {  // there (within a count, at a count in
                rate_[j] = 0.0f;                   // kp periods: stopped at once)
                steps_[j] = home_goal_;
                if (phase_ == BACK) {
                    phase_ = LOCATE;
                    home_from_ = steps_[j];
                } else {
                    home_next();
                }
                return 0.0f;
            }
            return clamp(settings.kp[j] * error, -back, back);
        }
    }
}

AckResult Controller::handle(const Message& m, uint16_t seq, uint32_t now_us) {
    const Value* v = m.fields;
    switch (m.kind) {
        case ESTOP:
            estop(NONE);
            return OK;
        case HEARTBEAT:
            last_heard_us_ = now_us;
            return OK;
        case HOME:  // from ENABLED (the drives holding): the cycle, then ENABLED again
            if (state != ENABLED) return REJECTED;
            state = HOMING;
            homed = 0;
            has_target_ = false;
            home_index_ = 0;
            phase_ = SEEK;
            home_from_ = steps_[kHomeOrder[0]];
            last_heard_us_ = now_us;
            return OK;
        case SETPOINT: {
            if (state != ENABLED) return REJECTED;
            for (int j = 0; j < kJoints; ++j) {  // beyond a limit, or faster than the drive
                if (v[1 + j].f < settings.lower[j] || v[1 + j].f > settings.upper[j] ||
                    fabsf(v[5 + j].f) > settings.max_velocity[j]) {
                    fail(BAD_SETPOINT);
                    return INVALID;
                }
            }
            for (int j = 0; j < kJoints; ++j) {  // in counts: converted once, not per period
                target_[j] = v[1 + j].f * kCountsPerRad;
                feedforward_[j] = v[5 + j].f * kCountsPerRad;
            }
            has_target_ = true;
            target_us_ = now_us;
            last_setpoint = seq;
            last_heard_us_ = now_us;
            return OK;
        }
        case ENABLE:
            if (v[0].i == 0) {
                if (state == HOMING) homed = 0;  // the cycle ends early: nothing homed
                if (state == ENABLED || state == HOMING) state = IDLE;
                releasing_ = false;
                return OK;
            }
            if (state != IDLE) return REJECTED;
            if (!brake) {  // still decelerating from a disable: drives and brakes as enabled
                enabled(now_us);
            } else if (!releasing_) {  // powered now, ENABLED once the brakes are free
                releasing_ = true;
                drives = true;
                released_us_ = now_us;
            }
            return OK;
        case CONVEYOR:
            belt = static_cast<uint8_t>(v[0].i);
            return OK;
        case SUCTION:
            if ((state == ESTOPPED || state == BOOT) && v[0].i != 0) return REJECTED;
            suction = v[0].i != 0;
            return OK;
        case RESET:
            if (state != FAULT && state != ESTOPPED) return OK;
            if (fault == ESTOP_BUTTON && button_) return REJECTED;
            state = IDLE;
            fault = NONE;
            // the step generators start again from where the joints are: an e-stop dropped
            // the steps that were in flight, and stepping to them moved the arm 6-10 mrad
            aligned_ = false;
            return OK;
        case CONFIGURE: {
            Settings s;
            for (int j = 0; j < kJoints; ++j) {
                s.kp[j] = v[j].f;
                s.ki[j] = v[4 + j].f;
                s.kd[j] = v[8 + j].f;
                s.max_velocity[j] = v[12 + j].f;
                s.max_acceleration[j] = v[16 + j].f;
                s.lower[j] = v[20 + j].f;
                s.upper[j] = v[24 + j].f;
                if (s.max_velocity[j] <= 0 || s.max_acceleration[j] <= 0 || s.kp[j] < 0 ||
                    s.lower[j] >= s.upper[j]) {
                    return INVALID;
                }
            }
            s.feedback_hz = static_cast<uint16_t>(v[28].i);
            s.watchdog_ms = static_cast<uint16_t>(v[29].i);
            if (s.feedback_hz < 1 || s.feedback_hz > 2000 || s.watchdog_ms < 10 ||
                s.watchdog_ms > 10000) {
                return INVALID;
            }
            settings = s;
            derive();
            return OK;
        }
        default:
            return INVALID;  // a controller-to-host type sent to the controller
    }
}

void Controller::tick(uint32_t now_us, const int32_t counts[kJoints], uint8_t inputs,
                      int32_t steps[kJoints], uint32_t period_us) {
    int32_t joint[kJoints];  // the joints' counts
    for (int j = 0; j < kJoints; ++j) joint[j] = counts[j] + origin_[j];
    if (releasing_ && now_us - released_us_ >= kBrakeReleaseUs) enabled(now_us);
    if (!aligned_) {
        for (int j = 0; j < kJoints; ++j) steps_[j] = static_cast<float>(joint[j]);
        aligned_ = true;
    }
    uint32_t elapsed = period_us ? period_us : now_us - last_tick_us_;
    float dt = ticked_ ? static_cast<float>(elapsed) * 1e-6f : 0.0f;
    ticked_ = true;
    last_tick_us_ = now_us;
    button_ = (inputs & ESTOP_PRESSED) != 0;
    if (state == BOOT && now_us - boot_us_ >= kBootUs) state = IDLE;
    if (button_ && state != ESTOPPED) estop(ESTOP_BUTTON);
    // a switch that opens stops the steps at once (not a controlled stop: 2 rad/s took
    // 0.44 rad to decelerate past the switch); one that stays open does not stop again, so
    // the joint can be driven off it (never further: below). One open at power-up trips as
    // the controller leaves BOOT.
    uint8_t limits = inputs & LIMITS;
    if (state != BOOT) {
        uint8_t opened = static_cast<uint8_t>(limits & ~switches_);
        if (state == HOMING) opened = home_switch(opened, joint);
        if (opened && state != ESTOPPED) hard_limit(joint);
        switches_ = limits;
    }
    if ((state == ENABLED || state == HOMING) && now_us - last_heard_us_ > settings.watchdog_ms * 1000UL) {
        fail(COMMS_TIMEOUT);
    }
    if (dt > 0.0f) {
        const Settings& s = settings;
        bool running_on = now_us - target_us_ < kSetpointHorizonUs;
        float age = static_cast<float>(running_on ? now_us - target_us_ : kSetpointHorizonUs)
            * 1e-6f;
        // one division per period, only for a derivative term (an AVR divides in ~500 cycles)
        float per_dt = uses_kd_ ? 1.0f / dt : 0.0f;
        for (int j = 0; j < kJoints; ++j) {  // in counts and counts/s
            float wanted = 0.0f;
            bool homing = state == HOMING && kHomeOrder[home_index_] == j;
            if (homing) {
                wanted = home_rate(j, limits);
            } else if (state == ENABLED) {
                float position = static_cast<float>(joint[j]);
                float target = position, feedforward = 0.0f;
                if (has_target_) {
                    float ahead = target_[j] + feedforward_[j] * age;
                    target = clamp(ahead, lower_[j], upper_[j]);
                    // the feed-forward as long as the setpoint runs on, never past a limit
                    if (running_on && order(target) == order(ahead)) feedforward = feedforward_[j];
                }
                float error = target - position;
                // a continuous deadband: the first count of error is not corrected (no
                // hunting), the rest is; a step to kp x a count at its edge made the rate
                // jump 13 % at 5 % speed and the steps uneven (the error of a plan a lead
                // ahead sits near a count at a steady speed; the model, on encoders, keeps
                // the jump: PROTOCOL.md)
                int32_t e = order(error);
                if (e > order(kDeadbandCounts)) error -= kDeadbandCounts;
                else if (e < order(-kDeadbandCounts)) error += kDeadbandCounts;
                else error = 0.0f;
                wanted = feedforward + s.kp[j] * error;
                // the integral and derivative terms only where configured: each costs the
                // AVR's software floats ~450 cycles a joint (they act on counts as on rad:
                // the gains are per second, the same in any unit of angle)
                if (uses_ki_ & (1 << j)) {
                    integral_[j] += error * dt;
                    wanted += s.ki[j] * integral_[j];
                }
                if (uses_kd_ & (1 << j)) wanted += s.kd[j] * (error - last_error_[j]) * per_dt;
                last_error_[j] = error;
            } else {
                integral_[j] = 0.0f;  // decelerate to a stop
            }
            if (state == ESTOPPED) {
                rate_[j] = 0.0f;
            } else {
                wanted = clamp(wanted, -max_rate_[j], max_rate_[j]);
                // brake for the soft limits: once stopping at the acceleration limit from
                // a period ahead would take the joint to one, nothing more towards it (a
                // stale or overshooting command stops at the limit, not into it)
                float r = rate_[j];
                int32_t moving = order(r), at = order(steps_[j]);
                // (only near a limit: its floats cost ~1,250 cycles a joint, the gate ~20)
                if (!homing && moving != 0 && (moving > 0) == (order(wanted) > 0) &&
                    (moving > 0 ? at > brake_high_key_[j] : at < brake_low_key_[j])) {
                    float ahead = steps_[j] + r * dt;
                    float room = moving > 0 ? high_steps_[j] - ahead : ahead - low_steps_[j];
                    if (order(r * r) >= order(twice_slew_[j] * room)) wanted = 0.0f;
                }
                float step = max_slew_[j] * dt;
                rate_[j] += clamp(wanted - rate_[j], -step, step);
            }
            if (!homing && (limits & (0x04 << j))) {  // on its switch: only away from that end
                bool high_end = order(steps_[j]) > order(middle_[j]);
                if (high_end ? order(rate_[j]) > 0 : order(rate_[j]) < 0) rate_[j] = 0.0f;
            }
            float next = steps_[j] + rate_[j] * dt;
            // the soft limits: never a step outward past them (0 counts of overtravel, a
            // stale or overshooting command included); a joint beyond one may only come back
            int32_t key = order(next);
            if (homing) {  // (the soft limits are not known yet)
                steps_[j] = next;
                continue;
            }
            if (key > high_key_[j] && order(rate_[j]) > 0) {
                next = order(steps_[j]) > high_key_[j] ? steps_[j] : high_steps_[j];
                rate_[j] = 0.0f;
            } else if (key < low_key_[j] && order(rate_[j]) < 0) {
                next = order(steps_[j]) < low_key_[j] ? steps_[j] : low_steps_[j];
                rate_[j] = 0.0f;
            }
            steps_[j] = next;
        }
    }
    power(now_us);
    if (steps) {
        for (int j = 0; j < kJoints; ++j) steps[j] = static_cast<int32_t>(lrintf(position(j)));
    }
}

}  // namespace armtwin
