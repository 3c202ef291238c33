#include "messages.h"

#include <math.h>
#include <string.h>

namespace armtwin {

const char* layout(uint8_t kind) {
    switch (kind) {
        case SETPOINT: return "I4f4f";
        case SUCTION: case ENABLE: case CONVEYOR: return "B";
        case ESTOP: case RESET: case HOME: return "";
        case HEARTBEAT: return "I";
        case CONFIGURE: return "4f4f4f4f4f4f4fHH";
        case STATE: return "I4i4fffBBBHBB";
        case ACK: return "BHB";
        case PART: return "IB4f";
        case STATUS: return "BHHHHH";
        default: return nullptr;
    }
}

namespace {

size_t width(char code) {
    switch (code) {
        case 'B': return 1;
        case 'H': return 2;
        default: return 4;  // I, i, f
    }
}

// Calls visit(code) for each field of a layout, repeat counts expanded.
template <typename Visit>
void each_field(const char* format, Visit visit) {
    int repeat = 0;
    for (const char* p = format; *p; ++p) {
        if (*p >= '0' && *p <= '9') {
            repeat = repeat * 10 + (*p - '0');
            continue;
        }
        for (int k = 0; k < (repeat ? repeat : 1); ++k) visit(*p);
        repeat = 0;
    }
}

bool is_kind(int64_t value) {
    return value >= 0 && value <= 0xFF && layout(static_cast<uint8_t>(value)) != nullptr;
}

// The enum fields' ranges, by type and field index: false for a value out of range.
bool enums_ok(const Message& m) {
    const Value* v = m.fields;
    switch (m.kind) {
        case CONVEYOR: return v[0].i <= 2;                    // BeltMode
        case PART: return v[1].i <= 2;                        // PieceKind
        case STATE:  // ControllerState, FaultCode, the homed joints' bits, the outputs' bits
                     // (BELT_FLUSH only with BELT)
            return v[12].i <= 5 && v[13].i <= 5 && v[15].i <= 0x0F && v[16].i <= 0x1F
                && (v[16].i & 0x18) != 0x10;
        case ACK: return is_kind(v[0].i) && v[2].i <= 2;      // Kind, AckResult
        default: return true;
    }
}

}  // namespace

size_t payload_size(const char* format) {
    size_t size = 0;
    each_field(format, [&](char code) { size += width(code); });
    return size;
}

Refusal decode(uint8_t kind, const uint8_t* payload, size_t length, Message& message) {
    const char* format = layout(kind);
    if (format == nullptr) return Refusal::UNKNOWN_KIND;
    if (length != payload_size(format)) return Refusal::LENGTH;
    message.kind = kind;
    message.count = 0;
    size_t at = 0;
    bool finite = true;
    each_field(format, [&](char code) {
        Value& value = message.fields[message.count++];
        value.i = 0;
        value.f = 0.0f;
        uint32_t raw = 0;  // little-endian on the wire, as on the AVR and x86-64
        memcpy(&raw, payload + at, width(code));
        at += width(code);
        if (code == 'f') {
            memcpy(&value.f, &raw, sizeof(float));
            finite = finite && isfinite(value.f);
        } else if (code == 'i') {
            value.i = static_cast<int32_t>(raw);
        } else {
            value.i = raw;
        }
    });
    if (!finite) return Refusal::NOT_FINITE;
    if (!enums_ok(message)) return Refusal::ENUM_RANGE;
    return Refusal::NONE;
}

size_t encode(const Message& message, uint8_t* out) {
    size_t at = 0;
    uint8_t index = 0;
    each_field(layout(message.kind), [&](char code) {
        const Value& value = message.fields[index++];
        uint32_t raw;
        if (code == 'f') {
            memcpy(&raw, &value.f, sizeof(float));
        } else {
            raw = static_cast<uint32_t>(value.i);
        }
        memcpy(out + at, &raw, width(code));  // little-endian, as the wire
        at += width(code);
    });
    return at;
}

}  // namespace armtwin
