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
  // Frames that leave together (the pucks' replies to one request): one
  // datagram over cannelloni, one write each on SocketCAN.
  virtual bool send_batch(const CanFrame* f, int count) {
    bool ok = true;
    for (int i = 0; i < count; ++i) ok = send(f[i]) && ok;
    return ok;
  }
  // Receive one frame, waiting at most timeout_us (0: do not wait). With
  // `waited_s`, how long (s) the frame had been in the socket when read (the
  // kernel's receive timestamp; 0 where the transport has none).
  virtual bool recv(CanFrame& f, int timeout_us, double* waited_s = nullptr) = 0;
  virtual std::string describe() const = 0;
};

// IPv4 address from host and port text; throws std::runtime_error naming it.
sockaddr_in ipv4_address(const std::string& host, const std::string& port);

// spec: "socketcan:can0" or "cannelloni:LOCAL_HOST:LOCAL_PORT:PEER_HOST:PEER_PORT".
// Throws std::runtime_error with the reason (e.g. no AF_CAN on this kernel).
CanBus* open_can(const std::string& spec);

}  // namespace wamd
