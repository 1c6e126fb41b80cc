// ude2-serve's requests, before anything runs: the limits a server holds to, the errors it answers with (one JSON
// line and an HTTP status naming the limit), and the parsing of a generation request from the bytes a client sent
// (JSON, or multipart/form-data with the JSON and an audio file). Nothing here touches a model or the disk, so the
// fuzz target `serve_request` runs all of it.
#pragma once

#include <cstdint>
#include <stdexcept>
#include <string>
#include <vector>

#include "core/config.h"

namespace ude2::serve {

// What the server refuses beyond (configs/serve.json's "limits"; every refusal names its key).
struct ServeLimits {
  int64_t max_body_bytes = 32 << 20;    // a request body (an uploaded audio file with its JSON)
  double max_audio_seconds = 120.0;     // an uploaded recording, once decoded
  double max_seconds = 60.0;            // the motion a job asks for (text: `seconds`; audio: its length)
  int64_t max_samples = 8;              // `num` of one job
  int64_t max_text_bytes = 1000;        // a caption
  int64_t queue = 16;                   // jobs waiting or running; one more is a 503
  int64_t workers = 1;                  // jobs run at once (each takes the intra-op threads)
  int64_t max_connections = 64;         // open HTTP and WebSocket connections; one more is a 503
  int64_t max_streams = 2;              // WebSocket streams at once; one more is refused (error, close 1013)
  double stream_max_seconds = 600.0;    // audio of one stream
  int64_t max_message_bytes = 1 << 20;  // one WebSocket message
  double job_ttl_s = 3600.0;            // a finished job's files are deleted this long after it ended
  int64_t jobs_kept = 1000;             // finished jobs remembered (the oldest go first, files and all)
  double read_timeout_s = 15.0;         // a request's headers and body, a stream's next message
  double drain_timeout_s = 60.0;        // SIGTERM: how long running jobs and streams may take to finish
  bool streams_first = true;            // a job on a model yields to its streams at each window (ModelLock)
};

template <class V>
void describe(V& v, ServeLimits& l) {
  v.field("max_body_bytes", l.max_body_bytes, config::in_range(1024, 1LL << 32));
  v.field("max_audio_seconds", l.max_audio_seconds, config::greater_than(0));
  v.field("max_seconds", l.max_seconds, config::greater_than(0));
  v.field("max_samples", l.max_samples, config::in_range(1, 100));
  v.field("max_text_bytes", l.max_text_bytes, config::in_range(1, 1 << 20));
  v.field("queue", l.queue, config::in_range(1, 100000));
  v.field("workers", l.workers, config::in_range(1, 64));
  v.field("max_connections", l.max_connections, config::in_range(1, 100000));
  v.field("max_streams", l.max_streams, config::in_range(0, 1000));
  v.field("stream_max_seconds", l.stream_max_seconds, config::greater_than(0));
  v.field("max_message_bytes", l.max_message_bytes, config::in_range(1024, 1LL << 30));
  v.field("job_ttl_s", l.job_ttl_s, config::greater_than(0));
  v.field("jobs_kept", l.jobs_kept, config::in_range(1, 1000000));
  v.field("read_timeout_s", l.read_timeout_s, config::greater_than(0));
  v.field("drain_timeout_s", l.drain_timeout_s, config::at_least(0));
  v.field("streams_first", l.streams_first);
}

// A refusal: the HTTP status, one line, and the limit's key when a limit refused it.
struct HttpError : std::runtime_error {
  HttpError(int status, const std::string& message, std::string limit = "")
      : std::runtime_error(message), status(status), limit(std::move(limit)) {}
  int status;
  std::string limit;
};

// {"error": message, "status": N[, "limit": key]}; error_json: that object on one line, a client's invalid UTF-8 in
// the message replaced.
Json error_object(const HttpError& e);
std::string error_json(const HttpError& e);

// A request's "sampling" object as the sample-section keys it means (kind sas -> semantic_aware, topp -> sample with
// top_k 0, top_p 0.9, ...), checked key by key: HttpError 400 naming sampling.KEY. Jobs and streams read it alike.
Json parse_sampling(const Json& sampling);

// One part of a multipart/form-data body.
struct FormPart {
  std::string name, filename, content_type, body;
};
// The parts of `body` under the boundary of `content_type` (RFC 7578). HttpError 400 for a missing boundary, a part
// without a name or a body that does not end with the closing boundary.
std::vector<FormPart> parse_multipart(const std::string& content_type, const std::string& body);

// What POST /v1/generate asks for, checked against the limits (not yet against a model).
struct GenerateRequest {
  std::string checkpoint;  // one of the loaded models' names ("" = the first)
  std::string modality;    // text | music | speech
  std::string text;        // text: the caption
  std::string audio;       // music, speech: the uploaded file's bytes
  std::string audio_ext;   // ".wav", ".flac", ".ogg" or ".mp3", from its first bytes
  double seconds = 0;      // 0: text until EOS, audio all of it
  int64_t seed = 1, num = 1;
  int64_t speaker = -1;            // -1: the model's default
  Json sampling = Json::object();  // the sample-section keys the client may set (kind, temperature, top_k, top_p)
  std::vector<std::string> formats{"bvh"};
};

// The request in `body` (Content-Type application/json, or multipart/form-data with the field `request` holding the
// JSON and the file `audio`). HttpError: 415 for another content type, 400 for bad JSON, an unknown key, a wrong
// type, a value out of range, a path where a name is expected; 413 for a caption, seconds or samples over the limit.
GenerateRequest parse_generate_request(const std::string& content_type, const std::string& body,
                                       const ServeLimits& limits);

// The audio file's extension by its first bytes (RIFF/WAVE, fLaC, OggS, ID3 or an MPEG frame sync), "" otherwise.
std::string sniff_audio(const std::string& bytes);

// A name a client may use for a model, job or file: 1 to 128 of [A-Za-z0-9._-], not starting with '.'.
bool safe_name(const std::string& s);

// The motion formats a job may ask for and the extension each file gets.
const std::vector<std::pair<std::string, std::string>>& job_formats();

}  // namespace ude2::serve
