// gpsim-bridge: a gpsim module that connects one simulated PIC18F1220 joint
// board to the outside world, so that host programs and tests can talk to the
// legacy firmware over real sockets.
//
// Why a module: stock gpsim has no external link to a simulated UART, and its
// own `usart` module only talks to a console. This module is a pin-level UART
// (it drives the PIC's RX pin and decodes the PIC's TX pin bit by bit, in
// simulated cycles), bridged to a TCP socket, plus a line-based control port
// that injects encoder edges, sets the AN0 voltage and reads registers.
//
// Pins of the module (attach them to the PIC with gpsim `node`/`attach`):
//   tx     -> PIC RB4/RX   (bytes from the host, serialised 8N1)
//   rx     <- PIC RB1/TX   (bytes to the host, decoded 8N1)
//   enc_a  -> PIC RB0/INT0 (encoder channel A, idles high)
//   enc_b  -> PIC RA3      (encoder channel B: the direction)
//   an0    -> PIC RA0/AN0  (a voltage source, 0..5 V)
//   pwm    <- PIC RB3/CCP1 (the PWM output, timed from its edges)
//
// Configuration comes from the environment (one gpsim process per board, so
// the launcher sets these per process):
//   BRIDGE_TX_CYCLES   instruction cycles per bit towards the PIC (default 16:
//                      gpsim's EUSART receiver samples early and misreads
//                      bytes at the nominal 17 cycles of SPBRG = 0x10; 16
//                      cycles, i.e. 125000 baud, is within the 2-3 % any real
//                      UART tolerates and is read correctly)
//   BRIDGE_TX_STOP     stop bits towards the PIC (default 2). At 16 cycles per
//                      bit a back-to-back 8N1 frame (160 cycles) is shorter than
//                      the PIC's own frame (170): its receiver would sample the
//                      stop bit in the next start bit. Two stop bits (176 cycles,
//                      88 us per byte) keep the byte rate within 1.5 % of a PC
//                      at 115200 baud (86.8 us), whose bits (17.4 cycles) are
//                      slower than the PIC's anyway.
//   BRIDGE_RX_CYCLES   cycles per bit from the PIC (default 17: 117647 baud)
//   BRIDGE_SPEED       1 = pace the simulation to real time (default),
//                      0 = free-running (about 30x real time on a 2 GHz core)
//   BRIDGE_POLL_CYCLES how often sockets are polled while there is traffic
//                      (default 100 = 50 us; 10x that when idle, where the
//                      pacing sleep wakes on socket input anyway)
//   BRIDGE_EDGE_CYCLES half period of injected encoder pulses (default 40)
//
// At start-up the module listens on two ephemeral TCP ports on 127.0.0.1 and
// prints one line to stdout:  BRIDGE-READY uart=<port> ctrl=<port>
// The UART port carries raw bytes both ways. The control port takes one
// command per line and answers one line, "ok ..." or "err ...":
//   ping                  -> ok <cycle count>
//   clock                 -> ok <instruction cycles per second>
//   reg <hex address>     -> ok <hex value>   (e.g. reg fbe = CCPR1L)
//   edges <n> <b>         -> ok <n>  after n falling edges of A with B = b
//                            (0 or 1) have been delivered, so the reply
//                            means "counted"
//   an0 <volts>           -> ok <volts>
//   pwm                   -> ok <period> <high>  (cycles, from the last edges of
//                            the PWM pin) or ok level <0|1> when it is steady
//   pwm_regs              -> ok <CCPR1L> <CCP1CON> <PORTB> (hex), read at one
//                            simulated instant, so a duty changing meanwhile
//                            (a new command, a watchdog trip) cannot tear
//                            the reading as three `reg` commands could
//   pwm_log               -> ok <cycle>:<CCPR1L>:<CCP1CON>:<RB2> ... (hex,
//                            oldest first): the last 64 changes of the duty
//                            registers and the direction pin (RB2), sampled
//                            at every socket poll (50 us
//                            while there is traffic, 500 us when idle), so a
//                            duty that a command set and the command watchdog
//                            later cleared can still be checked
//   pwm_edge              -> ok <cycle> <0|1>: when the PWM pin last changed
//                            and its level since (0 for a pin that never
//                            changed); once a PWM has stopped, when it stopped
//   pwm_low_max           -> ok <cycles>: the longest time the PWM pin stayed
//                            low since the previous pwm_low_max (or since the
//                            start), counting a low stretch still going on;
//                            then starts afresh. Shows whether a PWM was ever
//                            interrupted over a stretch of time.
//   stats                 -> ok framing_errors=<n> to_pic=<n> from_pic=<n>
//                            last_to_pic=<cycle>
//                            (bytes put on / decoded from the PIC's UART pins,
//                            and the cycle at which the last byte put on the
//                            RX pin ended: when the PIC had its last byte)
//   quit                  -> ok, then gpsim exits
//
// The module exits gpsim when its parent process goes away, so a test run
// that dies cannot leave simulators running.

#define IN_MODULE

#include <arpa/inet.h>
#include <fcntl.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <poll.h>
#include <sys/socket.h>
#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <deque>
#include <string>

#include <gpsim/gpsim_time.h>
#include <gpsim/modules.h>
#include <gpsim/processor.h>
#include <gpsim/registers.h>
#include <gpsim/stimuli.h>
#include <gpsim/trigger.h>

namespace {

long env_long(const char *name, long fallback) {
  const char *v = getenv(name);
  if (!v || !*v) return fallback;
  char *end = nullptr;
  long x = strtol(v, &end, 10);
  if (*end || x < 0) {
    fprintf(stderr, "gpsim-bridge: bad %s=%s, using %ld\n", name, v, fallback);
    return fallback;
  }
  return x;
}

// A listening TCP socket with at most one client, all non-blocking.
struct TcpPort {
  int listen_fd = -1;
  int client_fd = -1;
  int port = 0;

  bool open_listener() {
    listen_fd = socket(AF_INET, SOCK_STREAM, 0);
    if (listen_fd < 0) return false;
    int one = 1;
    setsockopt(listen_fd, SOL_SOCKET, SO_REUSEADDR, &one, sizeof one);
    sockaddr_in a{};
    a.sin_family = AF_INET;
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    a.sin_port = 0;
    if (bind(listen_fd, (sockaddr *)&a, sizeof a) < 0) return false;
    if (listen(listen_fd, 1) < 0) return false;
    socklen_t len = sizeof a;
    getsockname(listen_fd, (sockaddr *)&a, &len);
    port = ntohs(a.sin_port);
    fcntl(listen_fd, F_SETFL, O_NONBLOCK);
    return true;
  }

  // Accepts a waiting client (a new one replaces the old one).
  void accept_client() {
    int fd = accept(listen_fd, nullptr, nullptr);
    if (fd < 0) return;
    if (client_fd >= 0) close(client_fd);
    fcntl(fd, F_SETFL, O_NONBLOCK);
    int one = 1;
    setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);
    client_fd = fd;
  }

  // Reads what is available into `out`; false if the client went away.
  void read_into(std::string &out) {
    if (client_fd < 0) return;
    char buf[256];
    for (;;) {
      ssize_t n = recv(client_fd, buf, sizeof buf, 0);
      if (n > 0) {
        out.append(buf, (size_t)n);
        continue;
      }
      if (n == 0 || (errno != EAGAIN && errno != EWOULDBLOCK)) {
        close(client_fd);
        client_fd = -1;
      }
      return;
    }
  }

  void write_all(const std::string &s) {
    if (client_fd < 0) return;
    size_t off = 0;
    // Loopback with tiny messages: the socket buffer never fills in practice;
    // the bounded retry only guards against a stuck client.
    for (int tries = 0; off < s.size() && tries < 1000; tries++) {
      ssize_t n = send(client_fd, s.data() + off, s.size() - off, MSG_NOSIGNAL);
      if (n > 0) off += (size_t)n;
      else if (errno != EAGAIN) break;
    }
  }
};

class Bridge;

// Forwards a cycle-counter break to one member function of the bridge
// (a class can only be one TriggerObject, and the bridge needs several).
class Timer : public TriggerObject {
public:
  Timer(Bridge *b, void (Bridge::*f)()) : bridge(b), fn(f) {}
  void callback() override;
  void at_delta(guint64 cycles) { get_cycles().set_break_delta(cycles, this); }

private:
  Bridge *bridge;
  void (Bridge::*fn)();
};

// The module's input pin on the PIC's TX line: reports every level change.
// It has a pull-up, as a line receiver idles at mark: while the PIC's TX pin is
// still a floating input after reset, the line must read high, not as a start
// bit (which would become a stray byte to the host).
class RxPin : public IO_bi_directional_pu {
public:
  RxPin(Bridge *b, const char *n) : IO_bi_directional_pu(n), bridge(b) {
    bDrivenState = true;  // the line idles high
    bPullUp = true;
    Zpullup = 10e3;
    update_direction(0, true);
  }
  void setDrivenState(bool s) override;

private:
  Bridge *bridge;
};

// An input pin that times the PIC's PWM output: period and high time in
// cycles, from its edges, and the longest low stretch (a PWM that stopped).
class PwmPin : public IO_bi_directional {
public:
  explicit PwmPin(const char *n) : IO_bi_directional(n) {
    bDrivenState = false;
    update_direction(0, true);
  }
  void setDrivenState(bool s) override {
    bool changed = s != bDrivenState;
    IOPIN::setDrivenState(s);
    if (!changed) return;
    guint64 t = get_cycles().get();
    if (s) {
      if (rise) period = t - rise;
      rise = t;
      if (t - low_since > low_max) low_max = t - low_since;
    } else {
      if (rise) high = t - rise;
      low_since = t;
    }
    last_edge = t;
  }
  // The longest low stretch since the last call, the current one included;
  // the next call measures from now.
  guint64 take_low_max() {
    guint64 now = get_cycles().get();
    guint64 m = low_max;
    if (!bDrivenState) {
      if (now - low_since > m) m = now - low_since;
      low_since = now;
    }
    low_max = 0;
    return m;
  }
  guint64 rise = 0, period = 0, high = 0, last_edge = 0;
  guint64 low_since = 0, low_max = 0;
};

// A pin the module drives (UART tx, encoder A/B, AN0).
class OutPin : public IO_bi_directional {
public:
  OutPin(const char *n, bool level) : IO_bi_directional(n) {
    bDrivingState = level;
    update_direction(1, true);
  }
  void drive(bool level) { putState(level); }
  void drive_volts(double v) {
    set_Vth(v);
    setDrivingState(true);
    updateNode();
  }
};

class Bridge : public Module {
public:
  explicit Bridge(const char *name) : Module(name, "UART/encoder/AN0 bridge to TCP") {
    tx_cycles = env_long("BRIDGE_TX_CYCLES", 16);
    tx_stop_bits = env_long("BRIDGE_TX_STOP", 2);
    rx_cycles = env_long("BRIDGE_RX_CYCLES", 17);
    speed = env_long("BRIDGE_SPEED", 1);
    poll_cycles = env_long("BRIDGE_POLL_CYCLES", 100);
    edge_cycles = env_long("BRIDGE_EDGE_CYCLES", 40);
    if (tx_cycles < 4 || tx_stop_bits < 1 || rx_cycles < 4 || poll_cycles < 1 || edge_cycles < 1) {
      fprintf(stderr, "gpsim-bridge: cycle settings too small\n");
      exit(2);
    }

    create_pkg(6);
    tx = new OutPin("tx", true);
    rx = new RxPin(this, "rx");
    enc_a = new OutPin("enc_a", true);
    enc_b = new OutPin("enc_b", false);
    an0 = new OutPin("an0", true);  // a source at 0 V until told otherwise
    pwm = new PwmPin("pwm");
    IOPIN *pins[] = {tx, rx, enc_a, enc_b, an0, pwm};
    for (unsigned i = 0; i < 6; i++) {
      addSymbol(pins[i]);
      assign_pin(i + 1, pins[i]);
    }
    an0->set_Vth(0.0);

    if (!uart.open_listener() || !ctrl.open_listener()) {
      fprintf(stderr, "gpsim-bridge: cannot listen on 127.0.0.1: %s\n", strerror(errno));
      exit(2);
    }
    parent = getppid();
    printf("BRIDGE-READY uart=%d ctrl=%d\n", uart.port, ctrl.port);
    fflush(stdout);

    poll_timer.at_delta(poll_cycles);
  }

  static Module *construct(const char *name) { return new Bridge(name ? name : "bridge"); }

  // --- PIC TX line -> host -------------------------------------------------
  void rx_edge(bool level) {
    if (!level && !rx_busy) {  // falling edge of a start bit
      rx_busy = true;
      rx_bit = 0;
      rx_shift = 0;
      rx_timer.at_delta((guint64)rx_cycles / 2);  // middle of the start bit
    }
  }

  void rx_sample() {
    bool level = rx->getDrivenState();
    if (rx_bit == 0) {
      if (level) {  // glitch, not a start bit
        rx_busy = false;
        return;
      }
    } else if (rx_bit <= 8) {
      rx_shift |= (level ? 1u : 0u) << (rx_bit - 1);
    } else {
      rx_busy = false;
      if (level) {  // good stop bit
        uart_out.push_back((char)rx_shift);
        bytes_from_pic++;
      } else {
        framing_errors++;
      }
      return;
    }
    rx_bit++;
    rx_timer.at_delta((guint64)rx_cycles);
  }

  // --- host -> PIC RX line ---------------------------------------------------
  void tx_start_next() {
    if (tx_busy || uart_in.empty()) return;
    tx_byte = (unsigned char)uart_in.front();
    uart_in.pop_front();
    tx_busy = true;
    tx_bit = 0;
    tx->drive(false);  // start bit
    tx_timer.at_delta((guint64)tx_cycles);
  }

  void tx_next_bit() {
    tx_bit++;
    if (tx_bit <= 8) {
      tx->drive((tx_byte >> (tx_bit - 1)) & 1);
      tx_timer.at_delta((guint64)tx_cycles);
    } else if (tx_bit == 9) {
      tx->drive(true);  // stop bit(s)
      tx_timer.at_delta((guint64)(tx_cycles * tx_stop_bits));
    } else {
      tx_busy = false;
      bytes_to_pic++;
      last_to_pic = get_cycles().get();
      tx_start_next();  // back to back, as a PC UART sends a buffer
    }
  }

  // --- encoder pulses ---------------------------------------------------------
  void edge_step() {
    // A idles high; each pulse is A low for edge_cycles, then high again.
    if (enc_a->getDrivingState()) {
      enc_a->drive(false);  // the falling edge the PIC counts
    } else {
      enc_a->drive(true);
      if (--edges_left == 0) {
        ctrl_reply("ok " + std::to_string(edges_total));
        return;
      }
    }
    edge_timer.at_delta((guint64)edge_cycles);
  }

  // --- sockets, control, pacing -------------------------------------------
  // The periodic poll: socket I/O, then pacing. The pacing sleep wakes early
  // when a socket becomes readable, and the I/O is then done at once, so an
  // idle bridge can poll rarely (10x less often) without adding latency.
  void poll() {
    sample_pwm();
    io();
    if (pace()) io();
    bool active = get_cycles().get() < active_until;
    poll_timer.at_delta((guint64)(active ? poll_cycles : 10 * poll_cycles));
  }

  void io() {
    uart.accept_client();
    ctrl.accept_client();

    std::string in;
    uart.read_into(in);
    for (char c : in) uart_in.push_back(c);
    if (!in.empty()) host_bytes_arrived();
    if (!in.empty() || !uart_out.empty() || !uart_in.empty()) mark_active();
    if (!tx_busy && !uart_in.empty()) {
      auto now = std::chrono::steady_clock::now();
      if (!holding) {
        holding = true;
        hold_since = now;
      }
      // Caught up (perhaps a poll period past: start exactly in step), or held for
      // 300 us by a simulation too starved of CPU to catch up: go.
      if (caught_up() || now - hold_since > std::chrono::microseconds(300)) {
        holding = false;
        reanchor();
        tx_start_next();
      }
    }
    if (!uart_out.empty()) {
      uart.write_all(std::string(uart_out.begin(), uart_out.end()));
      uart_out.clear();
    }

    ctrl.read_into(ctrl_buf);
    size_t nl;
    while ((nl = ctrl_buf.find('\n')) != std::string::npos) {
      std::string line = ctrl_buf.substr(0, nl);
      ctrl_buf.erase(0, nl + 1);
      if (!line.empty() && line.back() == '\r') line.pop_back();
      control(line);
    }
  }

  // Sleeps for `seconds` or until one of the sockets is readable (ppoll has
  // nanosecond resolution; socket timeouts would round to a scheduler tick).
  bool sleep_or_readable(double seconds) {
    pollfd fds[4];
    int n = 0;
    for (int fd : {uart.listen_fd, uart.client_fd, ctrl.listen_fd, ctrl.client_fd}) {
      if (fd >= 0) fds[n++] = pollfd{fd, POLLIN, 0};
    }
    timespec ts;
    ts.tv_sec = (time_t)seconds;
    ts.tv_nsec = (long)((seconds - (double)ts.tv_sec) * 1e9);
    return ppoll(fds, (nfds_t)n, &ts, nullptr) > 0;
  }

  // Records the duty registers and the direction pin (RB2 of PORTB; not the
  // whole port, whose PWM and UART pins change all the time) when they changed
  // since the last poll.
  void sample_pwm() {
    Processor *cpu = get_active_cpu();
    if (!cpu || cpu->register_memory_size() <= 0xFBE) return;
    unsigned v = (cpu->rma[0xFBE].get_value() & 0xFF) << 16 |
                 (cpu->rma[0xFBD].get_value() & 0xFF) << 8 |
                 ((cpu->rma[0xF81].get_value() >> 2) & 1);
    if (!pwm_log.empty() && pwm_log.back().second == v) return;
    pwm_log.emplace_back(get_cycles().get(), v);
    if (pwm_log.size() > 64) pwm_log.pop_front();
  }

  void control(const std::string &line) {
    char word[32] = {0};
    if (sscanf(line.c_str(), "%31s", word) != 1) return;
    std::string cmd = word;
    if (cmd == "ping") {
      ctrl_reply("ok " + std::to_string(get_cycles().get()));
    } else if (cmd == "reg") {
      unsigned addr = 0;
      Processor *cpu = get_active_cpu();
      if (sscanf(line.c_str(), "%*s %x", &addr) != 1 || !cpu || addr >= cpu->register_memory_size()) {
        ctrl_reply("err reg needs a hex address inside register memory");
        return;
      }
      char buf[32];
      snprintf(buf, sizeof buf, "ok %02x", cpu->rma[addr].get_value() & 0xFF);
      ctrl_reply(buf);
    } else if (cmd == "edges") {
      long n = 0;
      int b = 0;
      if (sscanf(line.c_str(), "%*s %ld %d", &n, &b) != 2 || n < 1 || (b != 0 && b != 1)) {
        ctrl_reply("err edges needs <count >= 1> <B level 0|1>");
        return;
      }
      if (edges_left > 0) {
        ctrl_reply("err edges already in progress");
        return;
      }
      enc_b->drive(b == 1);
      edges_left = edges_total = n;
      edge_timer.at_delta((guint64)edge_cycles);  // let B settle first
    } else if (cmd == "an0") {
      double v = 0;
      if (sscanf(line.c_str(), "%*s %lf", &v) != 1 || v < 0.0 || v > 5.0) {
        ctrl_reply("err an0 needs a voltage 0..5");
        return;
      }
      an0->drive_volts(v);
      char buf[32];
      snprintf(buf, sizeof buf, "ok %.4f", v);
      ctrl_reply(buf);
    } else if (cmd == "pwm") {
      // "ok <period> <high>" in cycles while the output toggles; "ok level <0|1>"
      // when it has not completed a period in the last 1000 cycles (0 % or
      // 100 % duty; a 10 kHz PWM has a period of 200 cycles).
      const guint64 window = 1000;
      guint64 now = get_cycles().get();
      char buf[64];
      if (!pwm->last_edge || now - pwm->last_edge > window || !pwm->period ||
          pwm->period > window)
        snprintf(buf, sizeof buf, "ok level %d", pwm->getDrivenState() ? 1 : 0);
      else
        snprintf(buf, sizeof buf, "ok %llu %llu", (unsigned long long)pwm->period,
                 (unsigned long long)pwm->high);
      ctrl_reply(buf);
    } else if (cmd == "pwm_regs") {
      Processor *cpu = get_active_cpu();
      if (!cpu || cpu->register_memory_size() <= 0xFBE) {
        ctrl_reply("err no PIC18 register memory");
        return;
      }
      char buf[48];
      snprintf(buf, sizeof buf, "ok %02x %02x %02x", cpu->rma[0xFBE].get_value() & 0xFF,
               cpu->rma[0xFBD].get_value() & 0xFF, cpu->rma[0xF81].get_value() & 0xFF);
      ctrl_reply(buf);
    } else if (cmd == "pwm_log") {
      sample_pwm();
      std::string out = "ok";
      for (auto &e : pwm_log) {
        char buf[48];
        snprintf(buf, sizeof buf, " %llu:%02x:%02x:%02x", (unsigned long long)e.first,
                 e.second >> 16, (e.second >> 8) & 0xFF, e.second & 0xFF);
        out += buf;
      }
      ctrl_reply(out);
    } else if (cmd == "pwm_edge") {
      char buf[64];
      snprintf(buf, sizeof buf, "ok %llu %d", (unsigned long long)pwm->last_edge,
               pwm->getDrivenState() ? 1 : 0);
      ctrl_reply(buf);
    } else if (cmd == "pwm_low_max") {
      ctrl_reply("ok " + std::to_string(pwm->take_low_max()));
    } else if (cmd == "clock") {
      char buf[48];
      snprintf(buf, sizeof buf, "ok %.0f", get_cycles().instruction_cps());
      ctrl_reply(buf);
    } else if (cmd == "stats") {
      ctrl_reply("ok framing_errors=" + std::to_string(framing_errors) +
                 " to_pic=" + std::to_string(bytes_to_pic) +
                 " from_pic=" + std::to_string(bytes_from_pic) +
                 " last_to_pic=" + std::to_string(last_to_pic));
    } else if (cmd == "quit") {
      ctrl_reply("ok");
      exit(0);
    } else {
      ctrl_reply("err unknown command: " + cmd);
    }
  }

  void ctrl_reply(const std::string &s) { ctrl.write_all(s + "\n"); }

  // Traffic: pace tightly for the next few milliseconds.
  void mark_active() {
    active_until = get_cycles().get() + (guint64)(get_cycles().instruction_cps() * 5e-3);
  }

  // Simulated minus wall-clock time since the pacing anchor, in seconds.
  double ahead_s() {
    double sim_s = (double)(get_cycles().get() - c0) / get_cycles().instruction_cps();
    return sim_s - std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count();
  }

  // Host bytes go on the simulated line at the simulated time they arrived on
  // the wall clock, so that gaps between them are the same in both and a
  // transaction starts in step with the wall clock (a round trip is then never
  // shorter than the wire allows):
  //  - simulation ahead (it runs up to 500 us ahead while idle): re-anchor,
  //    simulated "now" becomes the wall clock's now;
  //  - behind by less than 2 ms (a sleep overshot): hold the bytes while the
  //    simulation runs at full speed to the moment they arrived (for at most
  //    300 us of wall time: a simulation starved of CPU may never catch up, and
  //    the hold adds to the latency a test measures);
  //  - behind by more (the CPU is so busy that real time cannot be kept):
  //    re-anchor rather than hold the bytes back.
  void host_bytes_arrived() {
    if (speed == 0 || !paced_once) return;
    double a = ahead_s();
    if (a > 0 || a < -2e-3) reanchor();
  }
  void reanchor() {
    if (speed == 0) return;
    paced_once = true;
    t0 = std::chrono::steady_clock::now();
    c0 = get_cycles().get();
  }
  bool caught_up() { return speed == 0 || !paced_once || ahead_s() >= 0; }

  // Keeps simulated time from running ahead of wall-clock time (speed 1): at
  // most 20 us ahead while there is traffic (so a measured round trip is never
  // shorter than the wire's), up to 500 us when idle (fewer, longer sleeps).
  // Returns true if it woke early because a socket became readable.
  bool pace() {
    auto now = std::chrono::steady_clock::now();
    guint64 cyc = get_cycles().get();
    if (!paced_once) {
      paced_once = true;
      t0 = now;
      c0 = cyc;
    }
    if (++polls_since_parent_check >= 2000) {
      polls_since_parent_check = 0;
      if (getppid() != parent) {
        fprintf(stderr, "gpsim-bridge: parent process gone, exiting\n");
        exit(0);
      }
    }
    if (speed == 0) return false;
    double sim_s = (double)(cyc - c0) / get_cycles().instruction_cps();
    double wall_s = std::chrono::duration<double>(now - t0).count();
    double ahead = sim_s - wall_s;
    double slack = cyc < active_until ? 20e-6 : 500e-6;
    if (ahead > slack) return sleep_or_readable(ahead);
    if (ahead < -0.5) {
      // Starved of CPU for long: do not race to catch up, start afresh.
      t0 = now;
      c0 = cyc;
    }
    return false;
  }

private:
  long tx_cycles, tx_stop_bits, rx_cycles, speed, poll_cycles, edge_cycles;
  OutPin *tx, *enc_a, *enc_b, *an0;
  RxPin *rx;
  PwmPin *pwm;
  TcpPort uart, ctrl;
  std::string ctrl_buf;
  std::deque<char> uart_in, uart_out;
  std::deque<std::pair<guint64, unsigned>> pwm_log;
  pid_t parent;

  Timer poll_timer{this, &Bridge::poll};
  Timer rx_timer{this, &Bridge::rx_sample};
  Timer tx_timer{this, &Bridge::tx_next_bit};
  Timer edge_timer{this, &Bridge::edge_step};

  bool rx_busy = false;
  unsigned rx_bit = 0, rx_shift = 0;
  unsigned long framing_errors = 0, bytes_to_pic = 0, bytes_from_pic = 0;
  guint64 last_to_pic = 0;
  bool tx_busy = false;
  unsigned tx_bit = 0;
  unsigned char tx_byte = 0;
  long edges_left = 0, edges_total = 0;

  bool paced_once = false;
  std::chrono::steady_clock::time_point t0;
  guint64 c0 = 0;
  guint64 active_until = 0;
  bool holding = false;
  std::chrono::steady_clock::time_point hold_since;
  unsigned polls_since_parent_check = 0;
};

void Timer::callback() { (bridge->*fn)(); }

void RxPin::setDrivenState(bool s) {
  bool changed = s != bDrivenState;
  IOPIN::setDrivenState(s);
  if (changed) bridge->rx_edge(s);
}

Module_Types available_modules[] = {
    {{"gpsim_bridge", "bridge"}, Bridge::construct},
    {{nullptr, nullptr}, nullptr},
};

}  // namespace

extern "C" {
Module_Types *get_mod_list(void) { return available_modules; }
void mod_list(void) { printf("gpsim_bridge\n"); }
}
