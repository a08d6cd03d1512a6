// Wire formats shared by `wamd` and its tests. Specification:
// bridge/wam_bridge/WIRE.md (UDP); Python codecs: bridge/wam_bridge/udp_protocol.py,
// can_protocol.py, cannelloni.py.
//
// UDP (thesis App. B.4, little-endian IEEE 754):
//   arm command  104 B: 13 float64 = id, pos[4], acc[4], vel[4]. id is an
//                integer 0..255: bits 0-2 mode (0 joint, 1 Cartesian, new:
//                2 impedance, 3 torque, 4 hold, 5 gravity, 6 via point), bits
//                3-4 position mask (1 x, 2 y, 3 z; required in mode 1 only),
//                bits 5-7 zero. Every double finite.
//   arm feedback 228 B: uint32 block (from 1), 28 float64 = wdes[4], wddes[4],
//                qdes[4], qddes[4], q[4], qd[4], tau[4]; w* NaN outside Cartesian.
//   hand command  32 B: up to 31 printable ASCII, padding, CR (13).
//   rich feedback v1 552 B, "WAMF" (controller -> host, on request).
//   parameter request v1 184 B, "WAMP": kind 1 set gains / 2 query gains /
//                3 rich feedback on-off / 4 clear faults / 5 keep-alive (no reply) /
//                6 open session (arg 1: observer) / 7 close session; seq; arg; kp[7], ki[7], kd[7] finite, >= 0,
//                slots >= dof zero. Reply v1 232 B, "WAMA": kind, dof, status,
//                seq, block, gains in effect, 48 B NUL-padded ASCII reason.
//   (tables: bridge/wam_bridge/WIRE.md, the specification of every packet)
// CAN (Barrett puck protocol, barrett_protocol.md §1-5): 11-bit ids
//   0x400 group flag | from<<5 | to; GET = [id]; SET = [id|0x80, 0, value LE
//   (2 or 4 bytes)]; position reply 3 B of 22-bit two's complement with
//   bit 7 of byte 0 set; packed torques [TORQ|0x80] + four 14-bit slots MSB first.
// cannelloni v2 (SocketCAN over UDP, big-endian): version 2, op 0 (data),
//   seq, u16 count; per frame u32 can_id (bit 31 EFF, 30 RTR, 29 ERR), u8 len,
//   data.
#pragma once

#include <array>
#include <cstddef>
#include <cstdint>

#include "wamctl/mode.hpp"

namespace wamctl::wire {

// ---------------------------------------------------------------- UDP
inline constexpr size_t kArmCommandSize = 104;
inline constexpr size_t kArmFeedbackSize = 228;
inline constexpr size_t kHandCommandSize = 32;

enum class CommandError : int {
  kOk = 0,
  kWrongSize,
  kNotFinite,
  kBadId,        // not an integer 0..255, or bits 5-7 set
  kUnknownMode,  // mode 7
  kBadMask,      // mask missing in Cartesian mode, or set in another mode
};
const char* to_string(CommandError e);

struct ArmCommand {
  int mode = 0;  // a WireMode id (mode.hpp)
  int mask = 0;  // 0 none, 1 x, 2 y, 3 z
  std::array<double, 4> pos{}, acc{}, vel{};
};

CommandError parse_arm_command(const uint8_t* data, size_t size, ArmCommand& out);
void encode_arm_command(const ArmCommand& c, uint8_t out[kArmCommandSize]);

struct ArmFeedback {
  uint32_t block = 0;
  std::array<double, 4> wdes{}, wddes{}, qdes{}, qddes{}, q{}, qd{}, tau{};
};
void encode_arm_feedback(const ArmFeedback& f, uint8_t out[kArmFeedbackSize]);

// ---- rich feedback v1 (packet 4)
inline constexpr size_t kRichFeedbackSize = 552;
struct RichFeedback {
  uint8_t dof = 4, mode = 0, flags = 0;
  uint32_t block = 1, faults = 0;
  uint64_t time_ns = 0;
  uint32_t period_ns = 0, compute_ns = 0, overruns = 0, accepted = 0, rejected = 0;
  std::array<double, 6> xdes{}, xddes{}, x{}, xd{};
  std::array<double, 7> qdes{}, qddes{}, q{}, qd{}, tau{};
  std::array<double, 4> hand{};
};
void encode_rich_feedback(const RichFeedback& f, uint8_t out[kRichFeedbackSize]);

// ---- parameter request / reply v1 (packets 5, 6)
inline constexpr size_t kParamRequestSize = 184;
inline constexpr size_t kParamReplySize = 232;
inline constexpr size_t kParamReasonSize = 48;
enum class ParamKind : int {
  kSetGains = 1, kQueryGains = 2, kRichFeedback = 3, kClearFaults = 4, kKeepAlive = 5, kOpenSession = 6,
  kCloseSession = 7
};
enum class ParamError : int {
  kOk = 0,
  kWrongSize,
  kBadMagic,
  kBadVersion,
  kBadHeader,    // reserved byte, unknown kind, dof, or arg not allowed for the kind
  kNotFinite,
  kNegative,     // a gain below 0
  kUnusedSlot,   // a gain slot at or above dof is not 0
};
const char* to_string(ParamError e);
struct ParamRequest {
  int kind = 0, dof = 0;
  uint32_t seq = 0, arg = 0;
  std::array<double, 7> kp{}, ki{}, kd{};
};
// True when `data` starts with the request's magic (to tell it from a
// thesis packet of the same size: none is 184 bytes, but the check is cheap).
bool is_param_request(const uint8_t* data, size_t size);
ParamError parse_param_request(const uint8_t* data, size_t size, ParamRequest& out);
void encode_param_request(const ParamRequest& r, uint8_t out[kParamRequestSize]);
struct ParamReply {
  int kind = 0, dof = 0;
  bool accepted = false;
  uint32_t seq = 0, block = 1;
  std::array<double, 7> kp{}, ki{}, kd{};
  const char* reason = "";  // truncated to 48 bytes
};
void encode_param_reply(const ParamReply& r, uint8_t out[kParamReplySize]);

// Validates a hand command packet; returns the command length without
// padding (the CR excluded), or -1 when malformed.
int parse_hand_command(const uint8_t* data, size_t size);

// ---------------------------------------------------------------- CAN
struct CanFrame {
  uint32_t id = 0;  // 11-bit standard id
  uint8_t len = 0;
  std::array<uint8_t, 8> data{};
};

// The puck protocol's numbers (barrett_protocol.md §2-7; libbarrett's
// puck.h, puck_group.h, safety_module.h), once for wamd and the emulator.
// Their Python side is wam_bridge.can_protocol; tests/wamd/test_wamd.py
// checks that the two agree.
inline constexpr int kNodeHost = 0, kNodeSafety = 10;
enum PuckGroup : int {
  kGroupAllMotors = 0,
  kGroupTorqueLower = 1,  // packed torques, pucks 1-4
  kGroupTorqueUpper = 2,  // packed torques, pucks 5-7
  kGroupPositionReply = 3,
  kGroupWam = 4,  // the per-tick position request
  kGroupHand = 5,
  kGroupPropertyReply = 6,
};
inline constexpr int kStatReset = 0, kStatReady = 2;                        // STAT
inline constexpr int kSafetyEstop = 0, kSafetyIdle = 1, kSafetyActive = 2;  // the safety module's MODE
inline constexpr int kPuckModeIdle = 0, kPuckModeTorque = 2;                // a motor puck's MODE
inline constexpr int kMaxPuckTorque = 8191;  // a packed torque slot's (14-bit) and MT's limit [puck units]

inline constexpr uint32_t kGroupFlag = 0x400;
inline uint32_t host_to_node(int node) { return static_cast<uint32_t>(node) & 0x1F; }
inline uint32_t host_to_group(int group) { return kGroupFlag | (static_cast<uint32_t>(group) & 0x1F); }
inline uint32_t reply_id(int from, int group) { return kGroupFlag | (uint32_t(from & 0x1F) << 5) | uint32_t(group & 0x1F); }
inline int id_from(uint32_t id) { return int((id >> 5) & 0x1F); }
inline int id_to(uint32_t id) { return int(id & 0x1F); }
inline bool id_is_group(uint32_t id) { return (id & kGroupFlag) != 0; }

CanFrame encode_get(uint32_t to_id, int property);
// width 16 (the thesis's 4-byte SET) or 32 (libbarrett's 6-byte SET)
CanFrame encode_set(uint32_t to_id, int property, int32_t value, int width = 32);
// A property reply: true with (property, value) when `f` is one.
bool decode_property(const CanFrame& f, int& property, int32_t& value);
// A packed 22-bit position reply (first value).
bool decode_packed_position(const CanFrame& f, int32_t& counts);
CanFrame encode_packed_position(int property, int32_t counts);
// Packed torques for up to four pucks (values clamped to ±kMaxPuckTorque).
CanFrame encode_packed_torques(uint32_t to_id, int torq_property, const int32_t* values, int count);
// The four signed 14-bit slots of a packed torque frame (8 bytes, SET bit set): true with
// the TORQ property id and the slots when `f` is one (the puck's side of the above).
bool decode_packed_torques(const CanFrame& f, int& torq_property, int32_t (&slots)[4]);

// ---------------------------------------------------------------- cannelloni
inline constexpr size_t kCannelloniMaxFrames = 32;
// Encodes `count` frames into `out` (capacity `cap`); returns bytes written or 0.
size_t encode_cannelloni(uint8_t seq, const CanFrame* frames, int count, uint8_t* out, size_t cap);
// Decodes up to `max` frames; returns the number decoded, or -1 if malformed.
int decode_cannelloni(const uint8_t* data, size_t size, CanFrame* frames, int max);

}  // namespace wamctl::wire
