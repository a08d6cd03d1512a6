// Shared-key authentication of the packets wamd receives (issue 12 item 5),
// for a wamd bound beyond loopback.
//
// An authenticated packet is the packet as the protocol defines it, then an
// 8-byte sequence number and a 32-byte tag:
//   seq  uint64 LE   the sender's CLOCK_REALTIME in ns, strictly increasing
//   tag  32 bytes    HMAC-SHA256(key, packet ‖ seq)  (RFC 2104, FIPS 180-4)
// wamd accepts it when the tag matches, the sequence number lies within
// `window` of wamd's own clock (a lab's NTP keeps hosts far closer), and it
// is above the last one accepted from that sender (address and port) and
// was not accepted before from any sender (the address and port are not under
// the tag: a replay from another port must fail too). A replay is stale, not
// above, or seen. The check allocates nothing.
#pragma once

#include <netinet/in.h>

#include <array>
#include <cstddef>
#include <cstdint>
#include <string>
#include <vector>

namespace wamd {

inline constexpr size_t kAuthTrailerSize = 40;  // bytes: seq (8) + tag (32)

// SHA-256 of data[0..n) (FIPS 180-4). -> out[32]
void sha256(const uint8_t* data, size_t n, uint8_t out[32]);
// HMAC-SHA256 (RFC 2104) of a ‖ b, so the packet and its sequence number
// need no copy. -> out[32]
void hmac_sha256(const std::vector<uint8_t>& key, const uint8_t* a, size_t na, const uint8_t* b, size_t nb,
                 uint8_t out[32]);

// The key of --auth-key-file: the file's bytes, or, when they are hex digits
// (trailing white space ignored), the bytes they spell. At least 16 bytes.
// Throws std::invalid_argument naming the file.
std::vector<uint8_t> read_key_file(const std::string& path);

class Authenticator {
 public:
  enum class Result { kOk, kBadTag, kStale, kReplay, kTooManySenders };

  Authenticator() = default;
  Authenticator(std::vector<uint8_t> key, double window_s);
  bool enabled() const { return !key_.empty(); }
  // Check the trailer of pkt[0..len) (len includes it) from `from` at
  // `now_ns` (CLOCK_REALTIME); on kOk the sender's sequence number advances.
  Result check(const uint8_t* pkt, size_t len, const sockaddr_in& from, int64_t now_ns);
  static const char* describe(Result r);

 private:
  struct Sender {
    uint32_t addr = 0;
    uint16_t port = 0;
    uint64_t last_seq = 0;  // 0: a free slot
  };
  std::vector<uint8_t> key_;
  int64_t window_ns_ = 0;
  // A slot is reused once its last sequence number is older than the window:
  // by then any replay of that sender's packets is stale anyway.
  std::array<Sender, 32> senders_{};
  // Every sequence number accepted within the window, from any sender (a
  // ring; once full, one below its oldest is refused, so the effective
  // window shrinks rather than a replay slipping through).
  std::array<uint64_t, 1024> seen_{};
  size_t seen_next_ = 0, seen_count_ = 0;
};

}  // namespace wamd
