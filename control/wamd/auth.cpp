#include "auth.hpp"

#include <algorithm>
#include <cstring>
#include <fstream>
#include <iterator>
#include <stdexcept>

namespace wamd {

namespace {

constexpr uint32_t kK[64] = {
    0x428a2f98, 0x71374491, 0xb5c0fbcf, 0xe9b5dba5, 0x3956c25b, 0x59f111f1, 0x923f82a4, 0xab1c5ed5,
    0xd807aa98, 0x12835b01, 0x243185be, 0x550c7dc3, 0x72be5d74, 0x80deb1fe, 0x9bdc06a7, 0xc19bf174,
    0xe49b69c1, 0xefbe4786, 0x0fc19dc6, 0x240ca1cc, 0x2de92c6f, 0x4a7484aa, 0x5cb0a9dc, 0x76f988da,
    0x983e5152, 0xa831c66d, 0xb00327c8, 0xbf597fc7, 0xc6e00bf3, 0xd5a79147, 0x06ca6351, 0x14292967,
    0x27b70a85, 0x2e1b2138, 0x4d2c6dfc, 0x53380d13, 0x650a7354, 0x766a0abb, 0x81c2c92e, 0x92722c85,
    0xa2bfe8a1, 0xa81a664b, 0xc24b8b70, 0xc76c51a3, 0xd192e819, 0xd6990624, 0xf40e3585, 0x106aa070,
    0x19a4c116, 0x1e376c08, 0x2748774c, 0x34b0bcb5, 0x391c0cb3, 0x4ed8aa4a, 0x5b9cca4f, 0x682e6ff3,
    0x748f82ee, 0x78a5636f, 0x84c87814, 0x8cc70208, 0x90befffa, 0xa4506ceb, 0xbef9a3f7, 0xc67178f2};

inline uint32_t rotr(uint32_t x, int n) { return (x >> n) | (x << (32 - n)); }

// Incremental SHA-256 over several pieces, no allocation.
struct Sha256 {
  uint32_t h[8] = {0x6a09e667, 0xbb67ae85, 0x3c6ef372, 0xa54ff53a, 0x510e527f, 0x9b05688c, 0x1f83d9ab, 0x5be0cd19};
  uint8_t block[64];
  size_t used = 0;
  uint64_t bytes = 0;

  void compress(const uint8_t* p) {
    uint32_t w[64];
    for (int i = 0; i < 16; ++i)
      w[i] = uint32_t(p[4 * i]) << 24 | uint32_t(p[4 * i + 1]) << 16 | uint32_t(p[4 * i + 2]) << 8 | p[4 * i + 3];
    for (int i = 16; i < 64; ++i) {
      const uint32_t s0 = rotr(w[i - 15], 7) ^ rotr(w[i - 15], 18) ^ (w[i - 15] >> 3);
      const uint32_t s1 = rotr(w[i - 2], 17) ^ rotr(w[i - 2], 19) ^ (w[i - 2] >> 10);
      w[i] = w[i - 16] + s0 + w[i - 7] + s1;
    }
    uint32_t a = h[0], b = h[1], c = h[2], d = h[3], e = h[4], f = h[5], g = h[6], k = h[7];
    for (int i = 0; i < 64; ++i) {
      const uint32_t t1 = k + (rotr(e, 6) ^ rotr(e, 11) ^ rotr(e, 25)) + ((e & f) ^ (~e & g)) + kK[i] + w[i];
      const uint32_t t2 = (rotr(a, 2) ^ rotr(a, 13) ^ rotr(a, 22)) + ((a & b) ^ (a & c) ^ (b & c));
      k = g; g = f; f = e; e = d + t1; d = c; c = b; b = a; a = t1 + t2;
    }
    h[0] += a; h[1] += b; h[2] += c; h[3] += d; h[4] += e; h[5] += f; h[6] += g; h[7] += k;
  }
  void update(const uint8_t* p, size_t n) {
    bytes += n;
    while (n > 0) {
      const size_t take = std::min(n, sizeof block - used);
      std::memcpy(block + used, p, take);
      used += take;
      p += take;
      n -= take;
      if (used == sizeof block) {
        compress(block);
        used = 0;
      }
    }
  }
  void finish(uint8_t out[32]) {
    const uint64_t bits = bytes * 8;
    const uint8_t one = 0x80, zero = 0;
    update(&one, 1);
    while (used != 56) update(&zero, 1);
    uint8_t len[8];
    for (int i = 0; i < 8; ++i) len[i] = uint8_t(bits >> (56 - 8 * i));
    update(len, 8);
    for (int i = 0; i < 8; ++i)
      for (int j = 0; j < 4; ++j) out[4 * i + j] = uint8_t(h[i] >> (24 - 8 * j));
  }
};

// constant time: the time to reject a tag says nothing about how much of it matched
bool equal_tags(const uint8_t* a, const uint8_t* b) {
  uint8_t d = 0;
  for (int i = 0; i < 32; ++i) d |= uint8_t(a[i] ^ b[i]);
  return d == 0;
}

int hex_value(char c) {
  if (c >= '0' && c <= '9') return c - '0';
  if (c >= 'a' && c <= 'f') return c - 'a' + 10;
  if (c >= 'A' && c <= 'F') return c - 'A' + 10;
  return -1;
}

}  // namespace

void sha256(const uint8_t* data, size_t n, uint8_t out[32]) {
  Sha256 s;
  s.update(data, n);
  s.finish(out);
}

void hmac_sha256(const std::vector<uint8_t>& key, const uint8_t* a, size_t na, const uint8_t* b, size_t nb,
                 uint8_t out[32]) {
  uint8_t k[64] = {};
  if (key.size() > 64) sha256(key.data(), key.size(), k);
  else std::memcpy(k, key.data(), key.size());
  uint8_t pad[64];
  for (int i = 0; i < 64; ++i) pad[i] = k[i] ^ 0x36;
  Sha256 inner;
  inner.update(pad, 64);
  inner.update(a, na);
  inner.update(b, nb);
  uint8_t ih[32];
  inner.finish(ih);
  for (int i = 0; i < 64; ++i) pad[i] = k[i] ^ 0x5c;
  Sha256 outer;
  outer.update(pad, 64);
  outer.update(ih, 32);
  outer.finish(out);
}

std::vector<uint8_t> read_key_file(const std::string& path) {
  std::ifstream f(path, std::ios::binary);
  if (!f) throw std::invalid_argument("--auth-key-file " + path + ": cannot read it");
  std::string s((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
  while (!s.empty() && (s.back() == '\n' || s.back() == '\r' || s.back() == ' ' || s.back() == '\t')) s.pop_back();
  bool hex = !s.empty() && s.size() % 2 == 0;
  for (char c : s) hex = hex && hex_value(c) >= 0;
  std::vector<uint8_t> key;
  if (hex) {
    for (size_t i = 0; i < s.size(); i += 2) key.push_back(uint8_t(hex_value(s[i]) * 16 + hex_value(s[i + 1])));
  } else {
    key.assign(s.begin(), s.end());
  }
  if (key.size() < 16)
    throw std::invalid_argument("--auth-key-file " + path + ": the key has " + std::to_string(key.size()) +
                                " bytes, at least 16 are needed (e.g. 64 hex digits)");
  return key;
}

Authenticator::Authenticator(std::vector<uint8_t> key, double window_s)
    : key_(std::move(key)), window_ns_(int64_t(window_s * 1e9)) {
  if (!(window_s > 0)) throw std::invalid_argument("--auth-window must be positive");
}

Authenticator::Result Authenticator::check(const uint8_t* pkt, size_t len, const sockaddr_in& from, int64_t now_ns) {
  if (len < kAuthTrailerSize) return Result::kBadTag;
  const size_t body = len - kAuthTrailerSize;
  uint8_t tag[32];
  hmac_sha256(key_, pkt, body, pkt + body, 8, tag);
  if (!equal_tags(tag, pkt + body + 8)) return Result::kBadTag;
  uint64_t seq = 0;
  for (int i = 0; i < 8; ++i) seq |= uint64_t(pkt[body + i]) << (8 * i);
  const int64_t age = now_ns - int64_t(seq);
  if (age > window_ns_ || age < -window_ns_) return Result::kStale;
  Sender* slot = nullptr;
  Sender* free_slot = nullptr;
  for (auto& s : senders_) {
    if (s.last_seq && s.addr == from.sin_addr.s_addr && s.port == from.sin_port) {
      slot = &s;
      break;
    }
    if (!free_slot && (!s.last_seq || now_ns - int64_t(s.last_seq) > window_ns_)) free_slot = &s;
  }
  if (slot && seq <= slot->last_seq) return Result::kReplay;
  if (seen_count_ == seen_.size() && seq <= seen_[seen_next_]) return Result::kReplay;  // below the ring's oldest
  for (size_t i = 0; i < seen_count_; ++i)
    if (seen_[i] == seq) return Result::kReplay;
  if (!slot) {
    if (!free_slot) return Result::kTooManySenders;
    slot = free_slot;
    slot->addr = from.sin_addr.s_addr;
    slot->port = from.sin_port;
  }
  slot->last_seq = seq;
  seen_[seen_next_] = seq;
  seen_next_ = (seen_next_ + 1) % seen_.size();
  seen_count_ = std::min(seen_count_ + 1, seen_.size());
  return Result::kOk;
}

const char* Authenticator::describe(Result r) {
  switch (r) {
    case Result::kOk: return "ok";
    case Result::kBadTag: return "the tag does not match (wrong key, or the packet was changed)";
    case Result::kStale: return "the sequence number is outside the time window";
    case Result::kReplay: return "the sequence number was accepted before or is not above the sender's last (a replay)";
    case Result::kTooManySenders: return "too many authenticated senders at once";
  }
  return "?";
}

}  // namespace wamd
