// The firmware's codec against the Python codec's test vectors (tests/test_firmware_codec.py
// writes them and reads the answers). One request a line on stdin:
//   frame HEX   the wire bytes of one frame: "ok HEX" (decoded, then encoded again from the
//               message) or "refused REASON"
//   stream HEX  any bytes: "frame HEX" for each intact frame found, then "end"
#include <stdio.h>
#include <string.h>

#include "../core/framing.h"
#include "../core/messages.h"

using namespace armtwin;

namespace {

const char* reasons[] = {"none", "unknown_kind", "length", "not_finite", "enum_range"};

size_t from_hex(const char* text, uint8_t* out, size_t room) {
    size_t n = 0;
    while (text[0] && text[1] && n < room) {
        unsigned byte;
        if (sscanf(text, "%2x", &byte) != 1) break;
        out[n++] = static_cast<uint8_t>(byte);
        text += 2;
    }
    return n;
}

void print_hex(const char* tag, const uint8_t* data, size_t n) {
    printf("%s ", tag);
    for (size_t i = 0; i < n; ++i) printf("%02x", data[i]);
    printf("\n");
}

}  // namespace

int main() {
    static char line[1 << 20];
    static uint8_t bytes[1 << 19];
    while (fgets(line, sizeof line, stdin)) {
        line[strcspn(line, "\n")] = 0;
        const char* space = strchr(line, ' ');
        size_t n = space ? from_hex(space + 1, bytes, sizeof bytes) : 0;
        Decoder decoder;
        Frame frame;
        uint8_t wire[kMaxFrame];
        if (strncmp(line, "frame", 5) == 0) {
            bool found = false;
            for (size_t i = 0; i < n; ++i) found = decoder.feed(bytes[i], frame) || found;
            if (!found) {
                printf("refused framing\n");
                continue;
            }
            Message message;
            Refusal why = decode(frame.kind, frame.payload, frame.length, message);
            if (why != Refusal::NONE) {
                printf("refused %s\n", reasons[static_cast<int>(why)]);
                continue;
            }
            Frame again{frame.kind, frame.seq, 0, {}};
            again.length = static_cast<uint8_t>(encode(message, again.payload));
            print_hex("ok", wire, encode_frame(again, wire));
        } else {
            for (size_t i = 0; i < n; ++i) {
                if (decoder.feed(bytes[i], frame)) print_hex("frame", wire, encode_frame(frame, wire));
            }
            printf("end\n");
        }
        fflush(stdout);
    }
    return 0;
}
