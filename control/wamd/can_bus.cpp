#include "can_bus.hpp"

#include <arpa/inet.h>
#include <fcntl.h>
#include <linux/can.h>
#include <linux/can/raw.h>
#include <net/if.h>
#include <netinet/in.h>
#include <poll.h>
#include <sys/ioctl.h>
#include <sys/socket.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>
#include <ctime>
#include <stdexcept>
#include <vector>

namespace wamd {

namespace {

std::vector<std::string> split(const std::string& s, char sep) {
  std::vector<std::string> out;
  size_t a = 0;
  for (size_t b; (b = s.find(sep, a)) != std::string::npos; a = b + 1) out.push_back(s.substr(a, b - a));
  out.push_back(s.substr(a));
  return out;
}

bool wait_readable(int fd, int timeout_us) {
  // ppoll, not poll: poll's milliseconds rounded a 1.2 ms budget up to 2 ms,
  // a whole 500 Hz period, so a silent bus made every tick late
  pollfd p{fd, POLLIN, 0};
  const long us = timeout_us <= 0 ? 0 : timeout_us;
  const timespec ts{us / 1000000, (us % 1000000) * 1000L};
  return ::ppoll(&p, 1, &ts, nullptr) > 0 && (p.revents & POLLIN);
}

class SocketCan final : public CanBus {
 public:
  explicit SocketCan(const std::string& ifname) : name_(ifname) {
    fd_ = ::socket(PF_CAN, SOCK_RAW | SOCK_NONBLOCK, CAN_RAW);
    if (fd_ < 0)
      throw std::runtime_error("SocketCAN: cannot open a CAN socket (" + std::string(std::strerror(errno)) +
                               "); this kernel has no CAN support: use cannelloni:...");
    ifreq ifr{};
    std::strncpy(ifr.ifr_name, ifname.c_str(), IFNAMSIZ - 1);
    if (::ioctl(fd_, SIOCGIFINDEX, &ifr) < 0) throw std::runtime_error("SocketCAN: no interface " + ifname);
    sockaddr_can addr{};
    addr.can_family = AF_CAN;
    addr.can_ifindex = ifr.ifr_ifindex;
    if (::bind(fd_, reinterpret_cast<sockaddr*>(&addr), sizeof addr) < 0)
      throw std::runtime_error("SocketCAN: cannot bind " + ifname);
  }
  ~SocketCan() override { ::close(fd_); }
  bool send(const CanFrame& f) override {
    can_frame c{};
    c.can_id = f.id;
    c.can_dlc = f.len;
    std::memcpy(c.data, f.data.data(), f.len);
    return ::write(fd_, &c, sizeof c) == sizeof c;
  }
  bool recv(CanFrame& f, int timeout_us, double* waited_s) override {
    if (waited_s) *waited_s = 0.0;
    can_frame c{};
    if (::read(fd_, &c, sizeof c) != sizeof c) {
      if (!wait_readable(fd_, timeout_us) || ::read(fd_, &c, sizeof c) != sizeof c) return false;
    }
    if (c.can_id & (CAN_EFF_FLAG | CAN_RTR_FLAG | CAN_ERR_FLAG)) return false;
    f.id = c.can_id & CAN_SFF_MASK;
    f.len = c.can_dlc > 8 ? 8 : c.can_dlc;
    std::memcpy(f.data.data(), c.data, f.len);
    return true;
  }
  std::string describe() const override { return "socketcan:" + name_; }

 private:
  int fd_ = -1;
  std::string name_;
};

class Cannelloni final : public CanBus {
 public:
  Cannelloni(const sockaddr_in& local, const sockaddr_in& peer, std::string spec) : peer_(peer), spec_(std::move(spec)) {
    fd_ = ::socket(AF_INET, SOCK_DGRAM | SOCK_NONBLOCK, 0);
    if (fd_ < 0) throw std::runtime_error("cannelloni: cannot open a UDP socket");
    if (::bind(fd_, reinterpret_cast<const sockaddr*>(&local), sizeof local) < 0)
      throw std::runtime_error("cannelloni: cannot bind " + spec_ + ": " + std::strerror(errno));
    const int on = 1;  // kernel receive timestamps (CLOCK_REALTIME), for recv's waited_s
    ::setsockopt(fd_, SOL_SOCKET, SO_TIMESTAMPNS, &on, sizeof on);
    // 1 MiB, as the Python tunnel's: the default 208 KiB holds ~0.2 s of a 500 Hz bus's datagrams,
    // and a process stopped longer would lose the rest (a CAN bus loses nothing to a slow reader)
    const int rcvbuf = 1 << 20;
    ::setsockopt(fd_, SOL_SOCKET, SO_RCVBUF, &rcvbuf, sizeof rcvbuf);
  }
  ~Cannelloni() override { ::close(fd_); }
  bool send(const CanFrame& f) override {
    uint8_t buf[32];
    const size_t n = wamctl::wire::encode_cannelloni(seq_++, &f, 1, buf, sizeof buf);
    return n && ::sendto(fd_, buf, n, 0, reinterpret_cast<const sockaddr*>(&peer_), sizeof peer_) == ssize_t(n);
  }
  bool send_batch(const CanFrame* f, int count) override {
    uint8_t buf[16 * 13 + 5];
    if (count <= 0) return true;
    if (count > 16) return CanBus::send_batch(f, count);
    const size_t n = wamctl::wire::encode_cannelloni(seq_++, f, count, buf, sizeof buf);
    return n && ::sendto(fd_, buf, n, 0, reinterpret_cast<const sockaddr*>(&peer_), sizeof peer_) == ssize_t(n);
  }
  bool recv(CanFrame& f, int timeout_us, double* waited_s) override {
    if (pending_ < count_) {
      f = frames_[pending_++];
      if (waited_s) *waited_s = waited();
      return true;
    }
    for (int attempt = 0; attempt < 2; ++attempt) {
      uint8_t buf[2048];
      sockaddr_in from{};
      alignas(cmsghdr) char control[CMSG_SPACE(sizeof(timespec))];
      iovec iov{buf, sizeof buf};
      msghdr m{};
      m.msg_name = &from;
      m.msg_namelen = sizeof from;
      m.msg_iov = &iov;
      m.msg_iovlen = 1;
      m.msg_control = control;
      m.msg_controllen = sizeof control;
      const ssize_t n = ::recvmsg(fd_, &m, 0);
      if (n < 0) {
        if (attempt == 0 && wait_readable(fd_, timeout_us)) continue;
        return false;
      }
      if (from.sin_addr.s_addr != peer_.sin_addr.s_addr || from.sin_port != peer_.sin_port) return false;
      const int got = wamctl::wire::decode_cannelloni(buf, size_t(n), frames_, int(wamctl::wire::kCannelloniMaxFrames));
      if (got <= 0) return false;
      stamp_ = timespec{};
      for (cmsghdr* c = CMSG_FIRSTHDR(&m); c; c = CMSG_NXTHDR(&m, c))
        if (c->cmsg_level == SOL_SOCKET && c->cmsg_type == SCM_TIMESTAMPNS) std::memcpy(&stamp_, CMSG_DATA(c), sizeof stamp_);
      count_ = got;
      pending_ = 1;
      f = frames_[0];
      if (waited_s) *waited_s = waited();
      return true;
    }
    return false;
  }
  std::string describe() const override { return spec_; }

 private:
  // how long the datagram being read has been in the socket (its kernel stamp is CLOCK_REALTIME)
  double waited() const {
    if (!stamp_.tv_sec) return 0.0;
    timespec now;
    clock_gettime(CLOCK_REALTIME, &now);
    const double w = double(now.tv_sec - stamp_.tv_sec) + 1e-9 * double(now.tv_nsec - stamp_.tv_nsec);
    return w > 0 ? w : 0.0;
  }
  int fd_ = -1;
  timespec stamp_{};
  sockaddr_in peer_;
  std::string spec_;
  uint8_t seq_ = 0;
  CanFrame frames_[wamctl::wire::kCannelloniMaxFrames];
  int count_ = 0, pending_ = 0;
};

}  // namespace

sockaddr_in ipv4_address(const std::string& host, const std::string& port) {
  sockaddr_in a{};
  a.sin_family = AF_INET;
  try {
    a.sin_port = htons(static_cast<uint16_t>(std::stoi(port)));
  } catch (const std::exception&) {
    throw std::runtime_error("bad port '" + port + "'");
  }
  if (::inet_pton(AF_INET, host.c_str(), &a.sin_addr) != 1) throw std::runtime_error("bad IPv4 address " + host);
  return a;
}

CanBus* open_can(const std::string& spec) {
  const auto parts = split(spec, ':');
  if (parts.size() == 2 && parts[0] == "socketcan") return new SocketCan(parts[1]);
  if (parts.size() == 5 && parts[0] == "cannelloni")
    return new Cannelloni(ipv4_address(parts[1], parts[2]), ipv4_address(parts[3], parts[4]), spec);
  throw std::runtime_error("bad --can '" + spec +
                           "': expected socketcan:IFACE or cannelloni:LOCAL_HOST:LOCAL_PORT:PEER_HOST:PEER_PORT");
}

}  // namespace wamd
