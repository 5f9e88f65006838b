// The console's serial line (hal/serial_port.hpp): a pseudo-terminal opened
// as the box opens its tty, bytes both ways through raw mode (no echo, no
// line buffering, no CR/LF translation), read timeouts, and clear errors
// for a missing device, a file that is not a terminal and a bad baud rate.
#include <catch2/catch.hpp>

#include <fcntl.h>
#include <termios.h>
#include <unistd.h>

#include <cstdio>
#include <string>

#include "hullcap/hal/serial_port.hpp"

using namespace hullcap;

TEST_CASE("a pty carries raw bytes both ways, with read timeouts") {
  std::string slave;
  auto master = hal::open_pty(&slave);
  REQUIRE(master.ok());
  REQUIRE(slave.rfind("/dev/pts/", 0) == 0);
  // the "terminal program" side opens the slave as a serial device
  auto port = hal::open_serial(slave, 115200);
  REQUIRE(port.ok());
  char buf[64];
  CHECK((*port)->read(buf, sizeof buf, 20) == 0);  // nothing yet: timeout
  const std::string bytes("get mode\r\x1b[A\x7f\x03\n", 15);
  REQUIRE((*master)->write(bytes) == 0);
  std::string got;
  for (int i = 0; i < 50 && got.size() < bytes.size(); ++i) {
    const int n = (*port)->read(buf, sizeof buf, 100);
    REQUIRE(n >= 0);
    got.append(buf, static_cast<size_t>(n));
  }
  CHECK(got == bytes);  // raw: Ctrl-C, CR, ESC, DEL arrive as bytes, no echo added
  REQUIRE((*port)->write("OK\r\n") == 0);
  got.clear();
  for (int i = 0; i < 50 && got.size() < 4; ++i) {
    const int n = (*master)->read(buf, sizeof buf, 100);
    REQUIRE(n >= 0);
    got.append(buf, static_cast<size_t>(n));
  }
  CHECK(got == "OK\r\n");
  // raw mode really is set on the device
  termios t{};
  REQUIRE(::tcgetattr((*port)->fd(), &t) == 0);
  CHECK((t.c_lflag & (ECHO | ICANON | ISIG)) == 0);
  CHECK(cfgetospeed(&t) == B115200);
}

TEST_CASE("serial errors name the device and the reason") {
  auto missing = hal::open_serial("/dev/ttyNOPE9", 115200);
  REQUIRE_FALSE(missing.ok());
  CHECK(missing.error().text().rfind("/dev/ttyNOPE9: cannot open", 0) == 0);
  const std::string file = std::string(HULLCAP_TEST_TMP) + "/not_a_tty";
  FILE* f = std::fopen(file.c_str(), "w");
  REQUIRE(f);
  std::fclose(f);
  auto not_tty = hal::open_serial(file, 115200);
  REQUIRE_FALSE(not_tty.ok());
  CHECK(not_tty.error().text() == file + ": not a terminal device");
  auto baud = hal::open_serial("-", 12345);
  REQUIRE_FALSE(baud.ok());
  CHECK(baud.error().text() == "-: unsupported baud rate 12345");
  CHECK(hal::valid_baud(9600));
  CHECK(hal::valid_baud(4000000));
  CHECK_FALSE(hal::valid_baud(0));
}
