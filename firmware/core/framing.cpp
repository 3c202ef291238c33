#include "framing.h"

namespace armtwin {

uint16_t crc16(const uint8_t* data, size_t length) {
    uint16_t crc = 0xFFFF;
    for (size_t i = 0; i < length; ++i) {
        crc ^= static_cast<uint16_t>(data[i]) << 8;
        for (int bit = 0; bit < 8; ++bit) {
            crc = (crc & 0x8000) ? static_cast<uint16_t>((crc << 1) ^ 0x1021)
                                 : static_cast<uint16_t>(crc << 1);
        }
    }
    return crc;
}

size_t cobs_encode(const uint8_t* in, size_t length, uint8_t* out) {
    size_t code_at = 0, o = 1;
    uint8_t code = 1;
    for (size_t i = 0; i < length; ++i) {
        if (in[i] == 0) {
            out[code_at] = code;
            code_at = o++;
            code = 1;
        } else {
            out[o++] = in[i];
            if (++code == 0xFF) {
                out[code_at] = code;
                code_at = o++;
                code = 1;
            }
        }
    }
    out[code_at] = code;
    return o;
}

int cobs_decode(const uint8_t* in, size_t length, uint8_t* out) {
    size_t i = 0, o = 0;
    while (i < length) {
        uint8_t code = in[i];
        size_t end = i + code;
        if (code == 0 || end > length) return -1;
        for (size_t k = i + 1; k < end; ++k) {
            if (in[k] == 0) return -1;
            out[o++] = in[k];
        }
        i = end;
        if (code != 0xFF && i < length) out[o++] = 0;
    }
    return static_cast<int>(o);
}

size_t encode_frame(const Frame& frame, uint8_t* out) {
    uint8_t body[kMaxBody];
    body[0] = frame.kind;
    body[1] = static_cast<uint8_t>(frame.seq & 0xFF);
    body[2] = static_cast<uint8_t>(frame.seq >> 8);
    body[3] = frame.length;
    for (size_t i = 0; i < frame.length; ++i) body[kHeader + i] = frame.payload[i];
    size_t n = kHeader + frame.length;
    uint16_t crc = crc16(body, n);
    body[n++] = static_cast<uint8_t>(crc & 0xFF);
    body[n++] = static_cast<uint8_t>(crc >> 8);
    out[0] = 0;
    size_t encoded = cobs_encode(body, n, out + 1);
    out[1 + encoded] = 0;
    return encoded + 2;
}

bool Decoder::feed(uint8_t byte, Frame& frame) {
    if (byte != 0) {
        if (size_ < kMaxEncoded) {
            buffer_[size_++] = byte;
        } else {  // an oversized run without a delimiter: dropped, counted once
            if (!skipping_) ++stats.resyncs;
            skipping_ = true;
            size_ = 0;
        }
        return false;
    }
    if (skipping_) {  // the tail of an oversized run: the next frame starts here
        skipping_ = false;
        size_ = 0;
        return false;
    }
    if (size_ == 0) return false;
    bool ok = parse(frame);
    size_ = 0;
    return ok;
}

bool Decoder::parse(Frame& frame) {
    uint8_t raw[kMaxEncoded];
    int n = cobs_decode(buffer_, size_, raw);
    if (n < static_cast<int>(kHeader + kCrc)) {
        ++stats.malformed;
        ++stats.resyncs;
        return false;
    }
    size_t body = static_cast<size_t>(n) - kCrc;
    uint16_t crc = static_cast<uint16_t>(raw[body] | (raw[body + 1] << 8));
    if (crc16(raw, body) != crc) {
        ++stats.crc_errors;
        ++stats.resyncs;
        return false;
    }
    if (raw[3] != body - kHeader) {
        ++stats.malformed;
        ++stats.resyncs;
        return false;
    }
    frame.kind = raw[0];
    frame.seq = static_cast<uint16_t>(raw[1] | (raw[2] << 8));
    frame.length = raw[3];
    for (size_t i = 0; i < frame.length; ++i) frame.payload[i] = raw[kHeader + i];
    ++stats.frames;
    return true;
}

}  // namespace armtwin
