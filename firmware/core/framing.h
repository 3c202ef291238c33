// Byte framing of the serial protocol (twin/link/PROTOCOL.md): COBS between 0x00 delimiters,
// CRC-16/CCITT-FALSE over type..payload. Plain C++ with no Arduino calls: the same source is
// built for the board and, with the host's g++, for the tests against the Python codec.
#pragma once

#include <stddef.h>
#include <stdint.h>

namespace armtwin {

constexpr size_t kHeader = 4;        // type u8, seq u16 LE, payload length u8
constexpr size_t kCrc = 2;           // crc16 LE
constexpr size_t kMaxPayload = 255;  // the length field is a byte
constexpr size_t kMaxBody = kHeader + kMaxPayload + kCrc;
constexpr size_t kMaxEncoded = kMaxBody + 2;  // COBS adds a byte per 254 (and one)
constexpr size_t kMaxFrame = kMaxEncoded + 2; // with both delimiters

// CRC-16/CCITT-FALSE: poly 0x1021, init 0xFFFF, no reflection; "123456789" -> 0x29B1.
uint16_t crc16(const uint8_t* data, size_t length);

// COBS: `length` bytes of `in` to `out` (room for length + length / 254 + 1 bytes), no 0x00.
size_t cobs_encode(const uint8_t* in, size_t length, uint8_t* out);
// The inverse into `out` (room for `length` bytes); -1 when `in` is not valid COBS.
int cobs_decode(const uint8_t* in, size_t length, uint8_t* out);

struct Frame {
    uint8_t kind;
    uint16_t seq;
    uint8_t length;
    uint8_t payload[kMaxPayload];
};

// The wire bytes of a frame into `out` (room for kMaxFrame): 0x00, COBS(body + crc), 0x00.
size_t encode_frame(const Frame& frame, uint8_t* out);
// The same from the frame's body already laid out (type, seq, length, payload: `n` bytes,
// with room for the 2 CRC bytes after them), as the board packs STATE: no copy.
size_t encode_body(uint8_t* body, size_t n, uint8_t* out);

struct DecoderStats {
    uint32_t frames = 0;
    uint32_t crc_errors = 0;
    uint32_t malformed = 0;
    uint32_t resyncs = 0;
};

// Feeds on bytes one at a time, like the Python Decoder: `feed` returns true when a byte
// completed an intact frame (then in `frame`); it never fails, it counts.
class Decoder {
public:
    bool feed(uint8_t byte, Frame& frame);
    DecoderStats stats;

private:
    bool parse(Frame& frame);
    uint8_t buffer_[kMaxEncoded];
    size_t size_ = 0;
    bool skipping_ = false;
};

}  // namespace armtwin
