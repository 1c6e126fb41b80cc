#include "cli/launch.h"

#include <arpa/inet.h>
#include <netinet/in.h>
#include <signal.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <cerrno>
#include <chrono>
#include <csignal>
#include <cstdlib>
#include <cstring>
#include <iostream>
#include <thread>

#include "core/error.h"

namespace ude2::cli {

namespace {

volatile std::sig_atomic_t g_term = 0;
extern "C" void on_term(int) { g_term = 1; }

// A port that was free a moment ago (the rendezvous binds it again at once).
int free_port() {
  const int fd = ::socket(AF_INET, SOCK_STREAM, 0);
  if (fd < 0) throw UserError(std::string("ude2-train --nproc: socket: ") + std::strerror(errno));
  sockaddr_in a{};
  a.sin_family = AF_INET;
  a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
  a.sin_port = 0;
  socklen_t len = sizeof a;
  if (::bind(fd, reinterpret_cast<sockaddr*>(&a), sizeof a) != 0 ||
      ::getsockname(fd, reinterpret_cast<sockaddr*>(&a), &len) != 0) {
    const std::string err = std::strerror(errno);
    ::close(fd);
    throw UserError("ude2-train --nproc: no free port on 127.0.0.1: " + err);
  }
  ::close(fd);
  return ntohs(a.sin_port);
}

int status_of(int st) { return WIFEXITED(st) ? WEXITSTATUS(st) : WIFSIGNALED(st) ? 128 + WTERMSIG(st) : 1; }

}  // namespace

bool inside_job() { return std::getenv("WORLD_SIZE") != nullptr; }

int local_workers(int requested, int64_t config_nproc) {
  const bool in_job = inside_job();
  if (requested > 1 && in_job)
    throw UserError("--nproc: WORLD_SIZE is set already (this process is a rank of a job); use one or the other");
  if (requested > 0) return requested;
  return in_job ? 1 : static_cast<int>(config_nproc);
}

std::vector<std::string> without_nproc(int argc, char** argv) {
  std::vector<std::string> out;
  for (int i = 0; i < argc; ++i) {
    const std::string a = argv[i];
    if (a == "--nproc") {
      ++i;
      continue;
    }
    if (a.rfind("--nproc=", 0) == 0) continue;
    out.push_back(a);
  }
  return out;
}

int launch_local(int nproc, const std::vector<std::string>& args, double grace_s) {
  const char* user_port = std::getenv("MASTER_PORT");
  const std::string port = user_port && *user_port ? user_port : std::to_string(free_port());
  std::vector<pid_t> pids;
  struct sigaction sa = {}, old_term = {};
  sa.sa_handler = on_term;
  sigemptyset(&sa.sa_mask);
  sigaction(SIGTERM, &sa, &old_term);
  for (int r = 0; r < nproc; ++r) {
    const pid_t pid = ::fork();
    if (pid < 0) throw UserError(std::string("ude2-train --nproc: fork: ") + std::strerror(errno));
    if (pid == 0) {
      sigaction(SIGTERM, &old_term, nullptr);
      ::setenv("WORLD_SIZE", std::to_string(nproc).c_str(), 1);
      ::setenv("RANK", std::to_string(r).c_str(), 1);
      ::setenv("LOCAL_RANK", std::to_string(r).c_str(), 1);
      ::setenv("LOCAL_WORLD_SIZE", std::to_string(nproc).c_str(), 1);
      ::setenv("MASTER_ADDR", "127.0.0.1", 1);
      ::setenv("MASTER_PORT", port.c_str(), 1);
      std::vector<char*> argv;
      for (const auto& a : args) argv.push_back(const_cast<char*>(a.c_str()));
      argv.push_back(nullptr);
      ::execv("/proc/self/exe", argv.data());
      std::cerr << "error: ude2-train --nproc: exec: " << std::strerror(errno) << "\n";
      ::_exit(kExitInternal);
    }
    pids.push_back(pid);
  }
  int first_failure = 0;
  size_t running = pids.size();
  bool forwarded = false;
  auto deadline = std::chrono::steady_clock::time_point::max();
  while (running > 0) {
    if (g_term && !forwarded) {
      for (pid_t p : pids)
        if (p > 0) ::kill(p, SIGTERM);
      forwarded = true;
    }
    if (std::chrono::steady_clock::now() > deadline) {
      for (size_t r = 0; r < pids.size(); ++r)
        if (pids[r] > 0) {
          std::cerr << "error: ude2-train --nproc: rank " << r << " still running " << grace_s
                    << " s after another failed; killing it\n";
          ::kill(pids[r], SIGKILL);
        }
      deadline = std::chrono::steady_clock::time_point::max();
    }
    int st = 0;
    const pid_t done = ::waitpid(-1, &st, WNOHANG);
    if (done == 0 || (done < 0 && errno == EINTR)) {
      std::this_thread::sleep_for(std::chrono::milliseconds(20));
      continue;
    }
    if (done < 0) break;
    for (size_t r = 0; r < pids.size(); ++r) {
      if (pids[r] != done) continue;
      pids[r] = -1;
      --running;
      const int code = status_of(st);
      if (code != 0 && first_failure == 0) {
        first_failure = code;
        const bool stopped = code == 128 + SIGINT || code == 128 + SIGTERM;  // asked to stop: they all are
        if (running > 0 && !stopped) {
          std::cerr << "error: ude2-train --nproc: rank " << r << " exited with status " << code << "; waiting up to "
                    << grace_s << " s for the other ranks\n";
        }
        if (running > 0) {
          deadline = std::chrono::steady_clock::now() + std::chrono::milliseconds(static_cast<int64_t>(grace_s * 1000));
        }
      }
    }
  }
  sigaction(SIGTERM, &old_term, nullptr);
  return first_failure;
}

void train_with_workers(int nproc, const std::string& config_path, double grace_s) {
  const int code = launch_local(nproc, {"ude2-train", "--config", config_path, "--skip-needs"}, grace_s);
  if (code == 0) return;
  const std::string what = config_path + ": its " + std::to_string(nproc) +
                           " workers (run.nproc) stopped with status " + std::to_string(code);
  if (code == kExitUser) throw UserError(what);
  if (code == kExitDiverged) throw DivergedError(what);
  if (code == kExitDistributed) throw DistributedError(what);
  if (code == 128 + SIGINT || code == 128 + SIGTERM) throw InterruptedError(what, code - 128);
  throw std::runtime_error(what);
}

}  // namespace ude2::cli
