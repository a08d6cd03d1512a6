// CAN transports for wamd: SocketCAN (production, Linux kernels with CAN)
// and cannelloni over UDP (SocketCAN-over-UDP, for machines without CAN and
// for the puck emulator). Both are non-blocking with a poll timeout.
#pragma once

#include <netinet/in.h>

#include <string>

#include "wamctl/wire.hpp"

namespace wamd {

using wamctl::wire::CanFrame;

class CanBus {
 public:
  virtual ~CanBus() = default;
  virtual bool send(const CanFrame& f) = 0;
  // Receive one frame, waiting at most timeout_us (0: do not wait).
  virtual bool recv(CanFrame& f, int timeout_us) = 0;
  virtual std::string describe() const = 0;
};

// IPv4 address from host and port text; throws std::runtime_error naming it.
sockaddr_in ipv4_address(const std::string& host, const std::string& port);

// spec: "socketcan:can0" or "cannelloni:LOCAL_HOST:LOCAL_PORT:PEER_HOST:PEER_PORT".
// Throws std::runtime_error with the reason (e.g. no AF_CAN on this kernel).
CanBus* open_can(const std::string& spec);

}  // namespace wamd
