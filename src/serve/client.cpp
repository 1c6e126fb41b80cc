#include "serve/client.h"

#include <cstring>
#include <thread>

#include "core/error.h"
#include "serve/beast.h"

namespace ude2::serve {

namespace {

tcp::socket connect(asio::io_context& ioc, const std::string& host, int port) {
  tcp::socket sock(ioc);
  boost::system::error_code ec;
  tcp::resolver resolver(ioc);
  const auto endpoints = resolver.resolve(host, std::to_string(port), ec);
  if (!ec) asio::connect(sock, endpoints, ec);
  if (ec) throw UserError(host + ":" + std::to_string(port) + ": cannot connect: " + ec.message());
  sock.set_option(tcp::no_delay(true), ec);  // small messages go out at once (see the server's)
  return sock;
}

}  // namespace

Json HttpAnswer::json() const {
  try {
    return Json::parse(body);
  } catch (const std::exception&) {
    return Json();
  }
}

HttpAnswer http_request(const std::string& host, int port, const std::string& method, const std::string& target,
                        const std::string& body, const Headers& headers) {
  asio::io_context ioc;
  auto sock = connect(ioc, host, port);
  http::request<http::string_body> req{http::string_to_verb(method), target, 11};
  req.set(http::field::host, host);
  req.set(http::field::connection, "close");
  bool typed = false;
  for (const auto& [k, v] : headers) {
    req.set(k, v);
    typed = typed || beast::iequals(k, "Content-Type");
  }
  if (!body.empty() && !typed) req.set(http::field::content_type, "application/json");
  req.body() = body;
  req.prepare_payload();
  boost::system::error_code ec;
  http::write(sock, req, ec);
  beast::flat_buffer buffer;
  http::response_parser<http::string_body> parser;
  parser.body_limit(1ULL << 31);
  http::read(sock, buffer, parser, ec);
  if (ec) throw UserError(method + " " + target + ": no answer: " + ec.message());
  HttpAnswer a;
  a.status = static_cast<int>(parser.get().result_int());
  a.body = parser.get().body();
  a.content_type = std::string(parser.get()[http::field::content_type]);
  return a;
}

std::string raw_exchange(const std::string& host, int port, const std::string& bytes, double timeout_s) {
  asio::io_context ioc;
  auto sock = connect(ioc, host, port);
  boost::system::error_code ec;
  asio::write(sock, asio::buffer(bytes), ec);
  sock.non_blocking(true, ec);
  std::string out;
  char buf[4096];
  const auto until = std::chrono::steady_clock::now() +
                     std::chrono::microseconds(static_cast<int64_t>(timeout_s * 1e6));
  while (std::chrono::steady_clock::now() < until) {
    const size_t n = sock.read_some(asio::buffer(buf), ec);
    if (ec == asio::error::would_block) {
      std::this_thread::sleep_for(std::chrono::milliseconds(2));
      continue;
    }
    if (ec) break;
    out.append(buf, n);
  }
  return out;
}

struct StreamClient::Impl {
  asio::io_context ioc;
  websocket::stream<tcp::socket> ws{ioc};
  beast::flat_buffer buffer;
  int64_t joints = 0;
  int code = 0;
};

StreamClient::StreamClient(const std::string& host, int port, const std::string& token, const std::string& target)
    : impl_(std::make_unique<Impl>()) {
  impl_->ws.next_layer() = connect(impl_->ioc, host, port);
  if (!token.empty())
    impl_->ws.set_option(websocket::stream_base::decorator([token](websocket::request_type& r) {
      r.set(http::field::authorization, "Bearer " + token);
    }));
  websocket::response_type res;
  boost::system::error_code ec;
  impl_->ws.handshake(res, host, target, ec);
  if (ec)
    throw UserError("WS " + target + ": upgrade refused (" + std::to_string(res.result_int()) + "): " + res.body());
  impl_->ws.read_message_max(1 << 26);
}

StreamClient::~StreamClient() = default;

void StreamClient::send_text(const std::string& text) {
  impl_->ws.text(true);
  impl_->ws.write(asio::buffer(text));
}

void StreamClient::send_binary(const std::string& bytes) {
  impl_->ws.binary(true);
  impl_->ws.write(asio::buffer(bytes));
}

void StreamClient::send_pcm(const int16_t* samples, size_t n) {
  std::string bytes(2 * n, '\0');
  for (size_t i = 0; i < n; ++i) {
    const auto u = static_cast<uint16_t>(samples[i]);
    bytes[2 * i] = static_cast<char>(u & 0xff);
    bytes[2 * i + 1] = static_cast<char>(u >> 8);
  }
  send_binary(bytes);
}

std::optional<StreamClient::Message> StreamClient::read() {
  auto& s = *impl_;
  s.buffer.clear();
  boost::system::error_code ec;
  s.ws.read(s.buffer, ec);
  if (ec) {
    s.code = static_cast<int>(s.ws.reason().code);
    return std::nullopt;
  }
  Message m;
  const std::string data = beast::buffers_to_string(s.buffer.data());
  if (!s.ws.got_binary()) {
    m.json = Json::parse(data);
    if (m.json.value("type", "") == "skeleton") s.joints = static_cast<int64_t>(m.json["joints"].size());
    return m;
  }
  m.binary = true;
  if (static_cast<int64_t>(data.size()) != 16 + 16 * s.joints)
    throw UserError("stream: a frame of " + std::to_string(data.size()) + " bytes, expected " +
                    std::to_string(16 + 16 * s.joints));
  std::memcpy(&m.frame.index, data.data(), 4);
  std::memcpy(m.frame.translation, data.data() + 4, 12);
  m.frame.quaternions.resize(4 * s.joints);
  std::memcpy(m.frame.quaternions.data(), data.data() + 16, 16 * s.joints);
  m.frame.received = std::chrono::steady_clock::now();
  return m;
}

int StreamClient::close_code() const { return impl_->code; }

void StreamClient::close() {
  boost::system::error_code ec;
  impl_->ws.close(websocket::close_code::normal, ec);
}

void StreamClient::drop() {
  boost::system::error_code ec;
  impl_->ws.next_layer().shutdown(tcp::socket::shutdown_both, ec);
  impl_->ws.next_layer().close(ec);
}

}  // namespace ude2::serve
