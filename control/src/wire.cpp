#include "wamctl/wire.hpp"

#include <cmath>
#include <cstring>

namespace wamctl::wire {

namespace {
double get_f64(const uint8_t* p) {
  double v;
  std::memcpy(&v, p, 8);  // little-endian host (x86, ARM): the wire order
  return v;
}
void put_f64(uint8_t* p, double v) { std::memcpy(p, &v, 8); }
static_assert(sizeof(double) == 8);
}  // namespace

const char* to_string(CommandError e) {
  switch (e) {
    case CommandError::kOk: return "ok";
    case CommandError::kWrongSize: return "wrong size";
    case CommandError::kNotFinite: return "NaN or infinite value";
    case CommandError::kBadId: return "id is not an integer 0..255 with bits 5-7 clear";
    case CommandError::kUnknownMode: return "unknown control mode";
    case CommandError::kBadMask: return "position mask missing (Cartesian) or set (other modes)";
  }
  return "?";
}

CommandError parse_arm_command(const uint8_t* data, size_t size, ArmCommand& out) {
  if (size != kArmCommandSize) return CommandError::kWrongSize;
  double v[13];
  for (int i = 0; i < 13; ++i) {
    v[i] = get_f64(data + 8 * i);
    if (!std::isfinite(v[i])) return CommandError::kNotFinite;
  }
  if (v[0] < 0 || v[0] > 255 || v[0] != std::floor(v[0])) return CommandError::kBadId;
  const int id = static_cast<int>(v[0]);
  if (id & 0xE0) return CommandError::kBadId;
  const int mode = id & 0x7, mask = (id >> 3) & 0x3;
  if (mode >= kWireModeCount) return CommandError::kUnknownMode;
  if ((mode == int(WireMode::kCartesian)) != (mask != 0)) return CommandError::kBadMask;
  out.mode = mode;
  out.mask = mask;
  for (int i = 0; i < 4; ++i) {
    out.pos[i] = v[1 + i];
    out.acc[i] = v[5 + i];
    out.vel[i] = v[9 + i];
  }
  return CommandError::kOk;
}

void encode_arm_command(const ArmCommand& c, uint8_t out[kArmCommandSize]) {
  put_f64(out, double(c.mode | (c.mask << 3)));
  for (int i = 0; i < 4; ++i) {
    put_f64(out + 8 * (1 + i), c.pos[i]);
    put_f64(out + 8 * (5 + i), c.acc[i]);
    put_f64(out + 8 * (9 + i), c.vel[i]);
  }
}

void encode_arm_feedback(const ArmFeedback& f, uint8_t out[kArmFeedbackSize]) {
  std::memcpy(out, &f.block, 4);
  const std::array<double, 4>* fields[] = {&f.wdes, &f.wddes, &f.qdes, &f.qddes, &f.q, &f.qd, &f.tau};
  uint8_t* p = out + 4;
  for (const auto* a : fields)
    for (double x : *a) {
      put_f64(p, x);
      p += 8;
    }
}

namespace {
void put_u32(uint8_t* p, uint32_t v) { std::memcpy(p, &v, 4); }
uint32_t get_u32(const uint8_t* p) {
  uint32_t v;
  std::memcpy(&v, p, 4);
  return v;
}
template <size_t N>
uint8_t* put_all(uint8_t* p, const std::array<double, N>& a) {
  for (double x : a) {
    put_f64(p, x);
    p += 8;
  }
  return p;
}
}  // namespace

void encode_rich_feedback(const RichFeedback& f, uint8_t out[kRichFeedbackSize]) {
  std::memcpy(out, "WAMF", 4);
  out[4] = 1;
  out[5] = f.dof;
  out[6] = f.mode;
  out[7] = f.flags;
  put_u32(out + 8, f.block);
  put_u32(out + 12, f.faults);
  std::memcpy(out + 16, &f.time_ns, 8);
  put_u32(out + 24, f.period_ns);
  put_u32(out + 28, f.compute_ns);
  put_u32(out + 32, f.overruns);
  put_u32(out + 36, f.accepted);
  put_u32(out + 40, f.rejected);
  put_u32(out + 44, 0);
  uint8_t* p = out + 48;
  for (const auto* a : {&f.xdes, &f.xddes, &f.x, &f.xd}) p = put_all(p, *a);
  for (const auto* a : {&f.qdes, &f.qddes, &f.q, &f.qd, &f.tau}) p = put_all(p, *a);
  put_all(p, f.hand);
}

const char* to_string(ParamError e) {
  switch (e) {
    case ParamError::kOk: return "ok";
    case ParamError::kWrongSize: return "wrong size";
    case ParamError::kBadMagic: return "bad magic";
    case ParamError::kBadVersion: return "unsupported version";
    case ParamError::kBadHeader: return "bad header (reserved, kind, dof or arg)";
    case ParamError::kNotFinite: return "NaN or infinite value";
    case ParamError::kNegative: return "negative gain";
    case ParamError::kUnusedSlot: return "gain slot at or above dof is not 0";
  }
  return "?";
}

bool is_param_request(const uint8_t* data, size_t size) { return size >= 4 && std::memcmp(data, "WAMP", 4) == 0; }

ParamError parse_param_request(const uint8_t* data, size_t size, ParamRequest& out) {
  if (size >= 5) {
    if (std::memcmp(data, "WAMP", 4) != 0) return ParamError::kBadMagic;
    if (data[4] != 1) return ParamError::kBadVersion;
  }
  if (size != kParamRequestSize) return ParamError::kWrongSize;
  const int kind = data[5], dof = data[6];
  const uint32_t seq = get_u32(data + 8), arg = get_u32(data + 12);
  if (data[7] != 0 || kind < 1 || kind > 7 || dof > 7) return ParamError::kBadHeader;
  std::array<double, 7>* g[3] = {&out.kp, &out.ki, &out.kd};
  // field order as the Python codec checks it: finite, then unused slots, then the header rules, then sign
  std::array<std::array<double, 7>, 3> v;
  for (int k = 0; k < 3; ++k)
    for (int i = 0; i < 7; ++i) {
      v[k][i] = get_f64(data + 16 + 56 * k + 8 * i);
      if (!std::isfinite(v[k][i])) return ParamError::kNotFinite;
    }
  for (int k = 0; k < 3; ++k)
    for (int i = dof; i < 7; ++i)
      if (v[k][i] != 0) return ParamError::kUnusedSlot;
  if (kind == 1) {
    if (dof < 1 || arg != 0) return ParamError::kBadHeader;
  } else {
    if (dof != 0) return ParamError::kBadHeader;
    if (arg > (kind == 3 || kind == 6 ? 1u : 0u)) return ParamError::kBadHeader;  // on/off, observer
  }
  for (int k = 0; k < 3; ++k)
    for (int i = 0; i < dof; ++i)
      if (v[k][i] < 0) return ParamError::kNegative;
  out.kind = kind;
  out.dof = dof;
  out.seq = seq;
  out.arg = arg;
  for (int k = 0; k < 3; ++k) *g[k] = v[k];
  return ParamError::kOk;
}

void encode_param_request(const ParamRequest& r, uint8_t out[kParamRequestSize]) {
  std::memcpy(out, "WAMP", 4);
  out[4] = 1;
  out[5] = uint8_t(r.kind);
  out[6] = uint8_t(r.dof);
  out[7] = 0;
  put_u32(out + 8, r.seq);
  put_u32(out + 12, r.arg);
  uint8_t* p = out + 16;
  for (const auto* a : {&r.kp, &r.ki, &r.kd}) p = put_all(p, *a);
}

void encode_param_reply(const ParamReply& r, uint8_t out[kParamReplySize]) {
  std::memcpy(out, "WAMA", 4);
  out[4] = 1;
  out[5] = uint8_t(r.kind);
  out[6] = uint8_t(r.dof);
  out[7] = r.accepted ? 0 : 1;
  put_u32(out + 8, r.seq);
  put_u32(out + 12, r.block);
  uint8_t* p = out + 16;
  for (const auto* a : {&r.kp, &r.ki, &r.kd}) {
    for (int i = 0; i < 7; ++i) {
      put_f64(p, i < r.dof ? (*a)[i] : 0.0);
      p += 8;
    }
  }
  std::memset(p, 0, kParamReasonSize);
  if (!r.accepted && r.reason) {
    size_t n = 0;
    for (; n < kParamReasonSize && r.reason[n]; ++n) {
      const char ch = r.reason[n];
      p[n] = uint8_t(ch >= 0x20 && ch <= 0x7E ? ch : '?');
    }
  }
}

int parse_hand_command(const uint8_t* data, size_t size) {
  if (size != kHandCommandSize || data[31] != 13) return -1;
  int len = 31;
  while (len > 0 && (data[len - 1] == ' ' || data[len - 1] == 0)) --len;
  if (len == 0) return -1;
  for (int i = 0; i < len; ++i)
    if (data[i] < 0x20 || data[i] > 0x7E) return -1;
  return len;
}

CanFrame encode_get(uint32_t to_id, int property) {
  CanFrame f;
  f.id = to_id;
  f.len = 1;
  f.data[0] = uint8_t(property & 0x7F);
  return f;
}

CanFrame encode_set(uint32_t to_id, int property, int32_t value, int width) {
  CanFrame f;
  f.id = to_id;
  f.data[0] = uint8_t(0x80 | (property & 0x7F));
  f.data[1] = 0;
  const uint32_t u = static_cast<uint32_t>(value);
  const int bytes = width == 16 ? 2 : 4;
  for (int i = 0; i < bytes; ++i) f.data[2 + i] = uint8_t((u >> (8 * i)) & 0xFF);
  f.len = uint8_t(2 + bytes);
  return f;
}

bool decode_property(const CanFrame& f, int& property, int32_t& value) {
  if ((f.len != 4 && f.len != 6) || !(f.data[0] & 0x80) || f.data[1] != 0) return false;
  property = f.data[0] & 0x7F;
  const int bytes = f.len - 2;
  uint32_t u = 0;
  for (int i = 0; i < bytes; ++i) u |= uint32_t(f.data[2 + i]) << (8 * i);
  if (bytes == 2) value = static_cast<int16_t>(u);  // sign-extended
  else value = static_cast<int32_t>(u);
  return true;
}

bool decode_packed_position(const CanFrame& f, int32_t& counts) {
  // byte 0 is 10vvvvvv (bit 7 set: SET-style, bit 6 clear: 22-bit values);
  // a 6-byte reply carries a second such value (the joint encoder)
  if ((f.len != 3 && f.len != 6) || (f.data[0] & 0xC0) != 0x80) return false;
  if (f.len == 6 && (f.data[3] & 0xC0) != 0x80) return false;
  uint32_t u = (uint32_t(f.data[0] & 0x3F) << 16) | (uint32_t(f.data[1]) << 8) | f.data[2];
  if (u & 0x200000) u |= 0xFFC00000u;  // sign = bit 21
  counts = static_cast<int32_t>(u);
  return true;
}

CanFrame encode_packed_position(int /*property*/, int32_t counts) {
  CanFrame f;
  const uint32_t u = static_cast<uint32_t>(counts) & 0x3FFFFF;
  f.len = 3;
  f.data[0] = uint8_t(0x80 | ((u >> 16) & 0x3F));
  f.data[1] = uint8_t((u >> 8) & 0xFF);
  f.data[2] = uint8_t(u & 0xFF);
  return f;
}

CanFrame encode_packed_torques(uint32_t to_id, int torq_property, const int32_t* values, int count) {
  CanFrame f;
  f.id = to_id;
  f.len = 8;
  f.data[0] = uint8_t(0x80 | (torq_property & 0x7F));
  uint64_t bits = 0;
  for (int i = 0; i < 4; ++i) {
    int32_t v = i < count ? values[i] : 0;
    if (v > kMaxPuckTorque) v = kMaxPuckTorque;
    if (v < -kMaxPuckTorque) v = -kMaxPuckTorque;
    bits |= uint64_t(static_cast<uint32_t>(v) & 0x3FFF) << (42 - 14 * i);
  }
  for (int b = 0; b < 7; ++b) f.data[1 + b] = uint8_t((bits >> (8 * (6 - b))) & 0xFF);
  return f;
}

bool decode_packed_torques(const CanFrame& f, int& torq_property, int32_t (&slots)[4]) {
  if (f.len != 8 || !(f.data[0] & 0x80)) return false;
  torq_property = f.data[0] & 0x7F;
  uint64_t bits = 0;
  for (int b = 0; b < 7; ++b) bits = (bits << 8) | f.data[1 + b];
  for (int i = 0; i < 4; ++i) {
    const uint32_t raw = uint32_t(bits >> (42 - 14 * i)) & 0x3FFF;
    slots[i] = (raw & 0x2000) ? int32_t(raw) - 0x4000 : int32_t(raw);
  }
  return true;
}

size_t encode_cannelloni(uint8_t seq, const CanFrame* frames, int count, uint8_t* out, size_t cap) {
  if (count < 0 || count > 0xFFFF || cap < 5) return 0;
  size_t n = 0;
  out[n++] = 2;  // version
  out[n++] = 0;  // DATA
  out[n++] = seq;
  out[n++] = uint8_t(count >> 8);
  out[n++] = uint8_t(count & 0xFF);
  for (int i = 0; i < count; ++i) {
    const CanFrame& f = frames[i];
    if (f.len > 8 || n + 5 + f.len > cap) return 0;
    const uint32_t id = f.id & 0x7FF;
    out[n++] = uint8_t(id >> 24);
    out[n++] = uint8_t(id >> 16);
    out[n++] = uint8_t(id >> 8);
    out[n++] = uint8_t(id);
    out[n++] = f.len;
    std::memcpy(out + n, f.data.data(), f.len);
    n += f.len;
  }
  return n;
}

int decode_cannelloni(const uint8_t* data, size_t size, CanFrame* frames, int max) {
  if (size < 5 || data[0] != 2 || data[1] != 0) return -1;
  const int count = (int(data[3]) << 8) | data[4];
  size_t p = 5;
  int got = 0;
  for (int i = 0; i < count; ++i) {
    if (p + 5 > size) return -1;
    const uint32_t id = (uint32_t(data[p]) << 24) | (uint32_t(data[p + 1]) << 16) | (uint32_t(data[p + 2]) << 8) |
                        data[p + 3];
    const uint8_t len = data[p + 4];
    p += 5;
    if (len & 0x80) return -1;  // CAN FD: not on the WAM's bus
    if (id & 0xE0000000u) return -1;  // extended, remote or error frames: not used by the pucks
    if (id > 0x7FF || len > 8 || p + len > size) return -1;
    if (got < max) {
      frames[got].id = id;
      frames[got].len = len;
      frames[got].data.fill(0);
      std::memcpy(frames[got].data.data(), data + p, len);
      ++got;
    }
    p += len;
  }
  if (p != size) return -1;
  return got;
}

}  // namespace wamctl::wire
