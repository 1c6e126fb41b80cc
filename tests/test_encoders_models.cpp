// Condition encoders: word tokenizer, built-in text/music/speech encoders, adapters, the TorchScript contract
// (tiny modules built here with torch::jit), config parsing, and a learning check.
// torch/script.h first: glog's CHECK (which it may pull in) must not replace Catch's.
#include <torch/script.h>
#include <torch/torch.h>

#include <catch2/catch.hpp>

#include <set>

#include "core/config.h"
#include "core/error.h"
#include "core/fs.h"
#include "encoders/encoders.h"
#include "helpers.h"
#include "io/audio.h"

using namespace ude2::encoders;
using ude2::Condition;
using ude2::Domain;
using ude2::test::error_of;

namespace {

Condition text_condition(std::vector<std::string> captions) {
  Condition c;
  c.domain = Domain::text;
  for (auto& t : captions) c.captions.push_back({t, "", 0, 0});
  return c;
}

Condition audio_condition(Domain d, double seconds, double hz, int64_t speaker = -1) {
  Condition c;
  c.domain = d;
  const auto n = static_cast<int64_t>(seconds * 16000);
  c.waveform = (torch::sin(torch::arange(n, torch::kFloat32) * (2 * M_PI * hz / 16000)) * 0.3).contiguous();
  c.speaker = speaker;
  return c;
}

std::vector<const Condition*> ptrs(const std::vector<Condition>& v) {
  std::vector<const Condition*> out;
  for (const auto& c : v) out.push_back(&c);
  return out;
}

TransformerOptions small_transformer() {
  TransformerOptions t;
  t.d_model = 32;
  t.layers = 2;
  t.heads = 4;
  t.ff_dim = 64;
  t.dropout = 0.0;
  t.max_length = 256;
  return t;
}

// Tiny TorchScript encoders with the contract's signatures.
std::string save_text_module(
    const std::string& path, int64_t width,
    const std::string& body = "def forward(self, ids):\n    return torch.embedding(self.table, ids)\n") {
  torch::jit::Module m("TextEnc");
  m.register_parameter("table", torch::randn({49408, width}), false);
  m.define(body);
  m.save(path);
  return path;
}

std::string save_audio_module(const std::string& path, int64_t width,
                              const std::string& body = "def forward(self, waveform, lengths):\n"
                                                        "    frames = waveform.unfold(1, 320, 320)\n"
                                                        "    return torch.matmul(frames, self.proj)\n") {
  torch::jit::Module m("AudioEnc");
  m.register_parameter("proj", torch::randn({320, width}) * 0.1, false);
  m.define(body);
  m.save(path);
  return path;
}

}  // namespace

TEST_CASE("[encoders] word tokenizer: vocabulary, ids, save and load", "[encoders]") {
  const auto t = WordTokenizer::build({"A person walks forward.", "a person jumps", "The person doesn't walk"});
  // Counts: person 3, a 2, then 1 each alphabetically: doesn't, forward, jumps, the, walk, walks.
  CHECK(t.size() == 4 + 8);
  CHECK(t.word(4) == "person");
  CHECK(t.word(5) == "a");
  CHECK(t.word(6) == "doesn't");
  CHECK(t.encode("A person, walks!") == std::vector<int64_t>{WordTokenizer::kBos, 5, 4, 11, WordTokenizer::kEos});
  CHECK(t.encode("a zebra") == std::vector<int64_t>{2, 5, WordTokenizer::kUnk, 3});
  CHECK(t.encode("a person walks forward", 3) == std::vector<int64_t>{2, 5, 3});
  const auto b = t.encode_batch({"a person", "walk"});
  CHECK(b.ids.sizes() == torch::IntArrayRef({2, 4}));
  CHECK(b.mask.sum().item<int64_t>() == 4 + 3);
  CHECK(b.ids[1][3].item<int64_t>() == WordTokenizer::kPad);

  ude2::test::TempDir dir("words");
  t.save(dir.file("words.txt"));
  const auto back = WordTokenizer::load(dir.file("words.txt"));
  CHECK(back.size() == t.size());
  CHECK(back.encode("the person walks") == t.encode("the person walks"));
  CHECK(WordTokenizer::build({"a a b c"}, {2, 0}).size() == 5);  // min_count 2 keeps "a" only

  dir.write("bad.txt", "hello\n");
  CHECK_THAT(error_of([&] { WordTokenizer::load(dir.file("bad.txt")); }),
             Catch::Contains("bad.txt") && Catch::Contains("not a word vocabulary"));
  dir.write("bad2.txt", "ude2-word-vocab 1\nwalk\t3\nrun three\n");
  CHECK_THAT(error_of([&] { WordTokenizer::load(dir.file("bad2.txt")); }),
             Catch::Contains("line 3 'run three': expected \"word<TAB>count\""));
}

TEST_CASE("[encoders] built-in text encoder batches captions of different lengths", "[encoders]") {
  TextEncoderOptions o;
  o.transformer = small_transformer();
  o.caption = "first";
  auto enc = std::dynamic_pointer_cast<BuiltinTextEncoderImpl>(make_text_encoder(
      o, "encoders.text", {"a person walks forward", "a person jumps up and down twice", "someone waves"}));
  REQUIRE(enc);
  enc->eval();
  std::vector<Condition> batch = {text_condition({"a person walks forward"}), text_condition({"someone waves"}),
                                  text_condition({"a person jumps up and down twice", "x"})};
  const auto e = enc->forward(ptrs(batch));
  REQUIRE(e.states.sizes() == torch::IntArrayRef({3, 9, 32}));  // longest: 7 words + start + end
  CHECK(e.mask.sum(1).to(torch::kCPU).equal(torch::tensor({6, 4, 9}, torch::kInt64)));
  CHECK(e.states[1].narrow(0, 4, 5).abs().max().item<float>() == 0.0f);  // padding states are zero
  // A caption's states do not depend on what it is batched with.
  const auto alone = enc->forward({&batch[1]});
  CHECK(torch::allclose(alone.states[0], e.states[1].narrow(0, 0, 4), 1e-4, 1e-5));
  // The caption index picks a paraphrase; seeded random choice is reproducible.
  const auto second = enc->forward({&batch[2]}, 1);
  CHECK(second.mask.sum().item<int64_t>() == 3);
  // Random choice (seeded): two encoders with the same seed pick the same paraphrases, and over a few calls
  // more than one paraphrase comes up (captions of 1..5 words tell them apart by length).
  o.caption = "random";
  Condition many =
      text_condition({"walks", "a walks", "a person walks", "a person walks forward", "a person walks forward slowly"});
  auto r1 = make_text_encoder(o, "encoders.text", {"a person walks forward slowly"});
  auto r2 = make_text_encoder(o, "encoders.text", {"a person walks forward slowly"});
  std::set<int64_t> lengths;
  for (int i = 0; i < 8; ++i) {
    const auto n1 = r1->forward({&many}).mask.sum().item<int64_t>();
    CHECK(r2->forward({&many}).mask.sum().item<int64_t>() == n1);
    lengths.insert(n1);
  }
  CHECK(lengths.size() > 1);
  Condition empty = text_condition({});
  CHECK(error_of([&] { enc->forward({&empty}); }) == "text condition has no caption");
}

TEST_CASE("[encoders] vocabulary saved with the model and required to build one", "[encoders]") {
  ude2::test::TempDir dir("text-vocab");
  TextEncoderOptions o;
  o.transformer = small_transformer();
  o.vocab = dir.file("words.txt");
  auto built = make_text_encoder(o, "model.encoders.text", {"walk forward", "walk back"});
  CHECK(ude2::fs::exists(o.vocab));
  auto loaded = std::dynamic_pointer_cast<BuiltinTextEncoderImpl>(make_text_encoder(o, "model.encoders.text"));
  CHECK(loaded->tokenizer().size() == 4 + 3);
  built->save_assets(dir.path());
  CHECK(WordTokenizer::load(dir.file("words.txt")).size() == 7);
  o.vocab = dir.file("none.txt");
  CHECK_THAT(error_of([&] { make_text_encoder(o, "model.encoders.text"); }),
             Catch::Contains("model.encoders.text.vocab:") && Catch::Contains("does not exist"));
}

TEST_CASE("[encoders] built-in music and speech encoders, speaker token, adapters", "[encoders]") {
  AudioEncoderOptions m = default_music_options();
  m.transformer = small_transformer();
  m.front_end.features = {"log_mel", "mfcc", "chroma", "onset"};  // no aubio here: fast
  auto music = make_audio_encoder(Domain::music, m, "encoders.music");
  music->eval();
  std::vector<Condition> clips = {audio_condition(Domain::music, 2.0, 440), audio_condition(Domain::music, 1.0, 220)};
  const auto e = music->forward(ptrs(clips));
  REQUIRE(e.states.sizes() == torch::IntArrayRef({2, 60, 32}));  // 2 s at 30 fps
  CHECK(e.mask.sum(1).equal(torch::tensor({60, 30}, torch::kInt64)));
  const auto alone = music->forward({&clips[1]});
  CHECK(torch::allclose(alone.states[0], e.states[1].narrow(0, 0, 30), 1e-4, 1e-5));

  // A strided second convolution: ceil(T / 2) states, the mask halved the same way, still batch-independent.
  m.conv_stride = 2;
  auto strided = make_audio_encoder(Domain::music, m, "encoders.music");
  strided->eval();
  const auto e2 = strided->forward(ptrs(clips));
  REQUIRE(e2.states.sizes() == torch::IntArrayRef({2, 30, 32}));
  CHECK(e2.mask.sum(1).equal(torch::tensor({30, 15}, torch::kInt64)));
  CHECK(torch::allclose(strided->forward({&clips[1]}).states[0], e2.states[1].narrow(0, 0, 15), 1e-4, 1e-5));
  m.conv_stride = 1;
  m.conv_kernel = 4;
  CHECK(error_of([&] { make_audio_encoder(Domain::music, m, "encoders.music"); }) ==
        "music.conv_kernel: 4 is even; an odd kernel keeps the states aligned with the frames");
  m.conv_kernel = 3;

  // With a cache folder, a second epoch over audio files reads the features back instead of decoding.
  ude2::test::TempDir dir("music-cache");
  ude2::io::write_wav(dir.file("a.wav"), clips[0].waveform, 16000, ude2::io::WavEncoding::float32);
  m.cache = dir.file("cache");
  auto cached = make_audio_encoder(Domain::music, m, "encoders.music");
  cached->eval();
  Condition from_file;
  from_file.domain = Domain::music;
  from_file.audio_path = dir.file("a.wav");
  const auto epoch1 = cached->forward({&from_file});
  const auto epoch2 = cached->forward({&from_file});
  const auto* cache = dynamic_cast<BuiltinAudioEncoderImpl&>(*cached).cache();
  CHECK(cache->misses() == 1);
  CHECK(cache->hits() == 1);
  CHECK(torch::equal(epoch1.states, epoch2.states));

  AudioEncoderOptions s = default_speech_options();
  s.transformer = small_transformer();
  s.num_speakers = 4;
  auto speech = make_audio_encoder(Domain::speech, s, "encoders.speech");
  speech->eval();
  std::vector<Condition> talk = {audio_condition(Domain::speech, 1.0, 200, 2),
                                 audio_condition(Domain::speech, 0.5, 300, -1)};
  const auto sp = speech->forward(ptrs(talk));
  REQUIRE(sp.states.sizes() == torch::IntArrayRef({2, 51 + 1, 32}));  // 50 Hz + the speaker token
  CHECK(sp.mask[0][51].item<bool>());
  CHECK_FALSE(sp.mask[1][51].item<bool>());  // unknown speaker: masked
  CHECK(sp.mask[1].sum().item<int64_t>() == 26);
  talk[0].speaker = 7;
  CHECK(error_of([&] { speech->forward(ptrs(talk)); }) == "speaker id 7 is out of range: num_speakers is 4");

  AdapterOptions a;
  a.d = 48;
  AdaptedEncoder adapted(music, a);
  adapted->eval();
  const auto ad = adapted->forward(ptrs(clips));
  CHECK(ad.states.sizes() == torch::IntArrayRef({2, 60, 48}));
  CHECK(ad.states[1].narrow(0, 30, 30).abs().max().item<float>() == 0.0f);
  a.hidden = 64;
  Adapter mlp(32, a);
  CHECK(mlp->forward(torch::randn({3, 5, 32})).sizes() == torch::IntArrayRef({3, 5, 48}));
  CHECK(mlp->parameters().size() == 6);  // two linears + layer norm
}

TEST_CASE("[encoders] built-in audio input statistics: running mean and variance of the real frames", "[encoders]") {
  AudioEncoderOptions s = default_speech_options();
  s.transformer = small_transformer();
  auto speech = make_audio_encoder(Domain::speech, s, "encoders.speech");
  auto& enc = dynamic_cast<BuiltinAudioEncoderImpl&>(*speech);
  // Two batches of [B, T, 2] frames with padding: the statistics must be those of the real frames only,
  // pooled over both batches.
  auto x1 = torch::tensor({1.0f, 10.0f, 3.0f, 30.0f, 99.0f, 99.0f}).view({1, 3, 2});
  auto m1 = torch::tensor({true, true, false}).view({1, 3});
  auto x2 = torch::tensor({5.0f, 50.0f, 7.0f, 70.0f}).view({2, 1, 2});
  auto m2 = torch::tensor({true, true}).view({2, 1});
  // normalize() works on the front end's channel count; build matching tensors by padding the channel dim.
  const int64_t c = feature_channels(s.front_end);
  auto widen = [&](const torch::Tensor& t) { return torch::cat({t, torch::zeros({t.size(0), t.size(1), c - 2})}, 2); };
  enc.train();
  enc.normalize(widen(x1), m1);
  const auto y = enc.normalize(widen(x2), m2);
  // Real frames: channel 0 = {1, 3, 5, 7} (mean 4, variance 5), channel 1 = {10, 30, 50, 70} (mean 40, var 500).
  const auto& mean = enc.named_buffers()["input_mean"];
  const auto& var = enc.named_buffers()["input_var"];
  CHECK(mean[0].item<double>() == Approx(4.0));
  CHECK(mean[1].item<double>() == Approx(40.0));
  CHECK(var[0].item<double>() == Approx(5.0));
  CHECK(var[1].item<double>() == Approx(500.0));
  CHECK(enc.named_buffers()["input_count"].item<double>() == 4.0);
  CHECK(y[1][0][0].item<float>() == Approx(3.0 / std::sqrt(5.0)).epsilon(1e-4));
  // In eval mode the statistics stay put, and are saved with the model.
  enc.eval();
  enc.normalize(widen(x1 * 100), m1);
  CHECK(enc.named_buffers()["input_mean"][0].item<double>() == Approx(4.0));
  CHECK(enc.named_buffers()["input_count"].item<double>() == 4.0);
}

TEST_CASE("[encoders] built-in audio keeps the features of file-less waveforms in memory", "[encoders]") {
  AudioEncoderOptions s = default_speech_options();
  s.transformer = small_transformer();
  auto speech = make_audio_encoder(Domain::speech, s, "encoders.speech");
  auto& enc = dynamic_cast<BuiltinAudioEncoderImpl&>(*speech);
  Condition a = audio_condition(Domain::speech, 1.0, 200), b = audio_condition(Domain::speech, 1.0, 300);
  const auto fa = enc.features(a);
  CHECK(enc.memory_hits() == 0);
  Condition a_copy = a;
  a_copy.waveform = a.waveform.clone();  // same samples, another tensor: a hit
  CHECK(torch::equal(enc.features(a_copy), fa));
  CHECK(enc.memory_hits() == 1);
  CHECK_FALSE(torch::equal(enc.features(b), fa));  // other samples: a miss
  CHECK(enc.memory_hits() == 1);
  s.memory_cache_mb = 0;
  auto off = make_audio_encoder(Domain::speech, s, "encoders.speech");
  auto& enc_off = dynamic_cast<BuiltinAudioEncoderImpl&>(*off);
  enc_off.features(a);
  enc_off.features(a);
  CHECK(enc_off.memory_hits() == 0);
}

TEST_CASE("[encoders] frozen encoders have no gradients and stay in eval mode", "[encoders]") {
  TextEncoderOptions o;
  o.transformer = small_transformer();
  o.frozen = true;
  auto enc = make_text_encoder(o, "text", {"walk forward"});
  for (const auto& p : enc->parameters()) CHECK_FALSE(p.requires_grad());
  AdaptedEncoder adapted(enc, AdapterOptions{});
  adapted->train();
  CHECK_FALSE(enc->is_training());
  CHECK(adapted->adapter->is_training());
  Condition c = text_condition({"walk forward"});
  const auto out = adapted->forward({&c});
  CHECK(out.states.requires_grad());  // the adapter still trains
}

TEST_CASE("[encoders] a built-in text encoder + adapter learns to tell captions apart", "[encoders]") {
  torch::manual_seed(3);
  TextEncoderOptions o;
  o.transformer = small_transformer();
  const std::vector<std::string> walk = {"a person walks forward", "someone walks slowly", "the man walks ahead"};
  const std::vector<std::string> jump = {"a person jumps up", "someone jumps high", "the man jumps twice"};
  std::vector<std::string> all = walk;
  all.insert(all.end(), jump.begin(), jump.end());
  AdapterOptions a;
  a.d = 2;
  a.layer_norm = false;
  AdaptedEncoder model(make_text_encoder(o, "text", all), a);
  std::vector<Condition> batch;
  for (const auto& t : all) batch.push_back(text_condition({t}));
  const auto labels = torch::tensor({0, 0, 0, 1, 1, 1}, torch::kInt64);
  torch::optim::Adam opt(model->parameters(), torch::optim::AdamOptions(3e-3));
  auto loss_now = [&] {
    const auto e = model->forward(ptrs(batch));
    const auto pooled = e.states.sum(1) / e.mask.sum(1, true).to(torch::kFloat32);
    return torch::cross_entropy_loss(pooled, labels);
  };
  const double before = loss_now().item<double>();
  for (int step = 0; step < 40; ++step) {
    opt.zero_grad();
    auto loss = loss_now();
    loss.backward();
    opt.step();
  }
  const double after = loss_now().item<double>();
  INFO("loss " << before << " -> " << after);
  CHECK(after < 0.2 * before);
}

TEST_CASE("[encoders] TorchScript text encoder: the contract and its errors", "[encoders]") {
  ude2::test::TempDir dir("ts-text");
  const std::string good = save_text_module(dir.file("text.pt"), 16);
  TorchScriptEncoderImpl enc(Domain::text, good, 16, 0.0, true, "encoders.text");
  auto ids = torch::zeros({2, 77}, torch::kInt64);
  ids[0][0] = 49406, ids[0][1] = 320, ids[0][2] = 2368, ids[0][3] = 49407;
  ids[1][0] = 49406, ids[1][1] = 49407;
  const auto e = enc.encode_ids(ids);
  REQUIRE(e.states.sizes() == torch::IntArrayRef({2, 77, 16}));
  CHECK(e.mask.sum(1).equal(torch::tensor({4, 2}, torch::kInt64)));  // up to the end of text
  CHECK_FALSE(e.states.requires_grad());

  CHECK(error_of([&] { TorchScriptEncoderImpl(Domain::text, good, 512, 0.0, true, "encoders.text"); }) ==
        "encoders.text.path: " + good +
            ": forward returned [2, 77, 16] for a batch of 2, expected [2, 77, 512] (encoders.text.output_dim = 512)");
  const std::string two = save_text_module(
      dir.file("two.pt"), 16, "def forward(self, ids, extra):\n    return torch.embedding(self.table, ids)\n");
  CHECK_THAT(error_of([&] { TorchScriptEncoderImpl(Domain::text, two, 16, 0.0, true, "encoders.text"); }),
             Catch::Contains("forward takes 2 input(s) (ids: Tensor, extra: Tensor)") &&
                 Catch::Contains("needs forward(ids: Tensor[B, 77] int64) -> Tensor[B, 77, 16]"));
  const std::string pooled = save_text_module(
      dir.file("pooled.pt"), 16, "def forward(self, ids):\n    return torch.embedding(self.table, ids).mean(1)\n");
  CHECK_THAT(error_of([&] { TorchScriptEncoderImpl(Domain::text, pooled, 16, 0.0, true, "encoders.text"); }),
             Catch::Contains("forward returned [2, 16] for a batch of 2, expected [2, 77, 16]"));
  CHECK_THAT(error_of([&] {
               TorchScriptEncoderImpl(Domain::text, dir.file("none.pt"), 16, 0.0, true, "encoders.text");
             }),
             Catch::Contains("encoders.text.path: ") && Catch::Contains("none.pt: no such file"));
  dir.write("junk.pt", "not a zip");
  CHECK_THAT(error_of([&] {
               TorchScriptEncoderImpl(Domain::text, dir.file("junk.pt"), 16, 0.0, true, "encoders.text");
             }),
             Catch::Contains("junk.pt: not a TorchScript file"));

  // Through the config path, with CLIP's tokenizer, on conditions.
  if (!ude2::test::have_input(!ude2::test::shared_data().empty(), "../shared/data")) return;
  TextEncoderOptions o;
  o.kind = "clip_torchscript";
  o.path = good;
  o.output_dim = 16;
  o.vocab = ude2::test::shared_data() + "/clip/bpe_simple_vocab_16e6.txt.gz";
  auto from_config = make_text_encoder(o, "encoders.text");
  Condition c = text_condition({"a photo of a cat"});
  const auto ce = from_config->forward({&c});
  CHECK(ce.mask.sum().item<int64_t>() == 7);
}

TEST_CASE("[encoders] TorchScript music and speech encoders on raw waveforms", "[encoders]") {
  ude2::test::TempDir dir("ts-audio");
  const std::string good = save_audio_module(dir.file("hubert.pt"), 8);
  AudioEncoderOptions s = default_speech_options();
  s.kind = "torchscript";
  s.path = good;
  s.output_dim = 8;
  s.frozen = true;
  s.num_speakers = 3;
  auto speech = make_audio_encoder(Domain::speech, s, "encoders.speech");
  std::vector<Condition> talk = {audio_condition(Domain::speech, 1.0, 200, 1),
                                 audio_condition(Domain::speech, 0.5, 300, 0)};
  const auto e = speech->forward(ptrs(talk));
  REQUIRE(e.states.sizes() == torch::IntArrayRef({2, 50 + 1, 8}));  // 16000 / 320 frames + speaker token
  CHECK(e.mask.sum(1).equal(torch::tensor({51, 26}, torch::kInt64)));

  AudioEncoderOptions m = default_music_options();
  m.kind = "torchscript";
  m.path = good;
  m.output_dim = 8;
  auto music = make_audio_encoder(Domain::music, m, "encoders.music");
  std::vector<Condition> songs = {audio_condition(Domain::music, 0.5, 440)};
  CHECK(music->forward(ptrs(songs)).states.size(1) == 25);
  CHECK_FALSE(music->parameters().empty());  // not frozen: the module's weights are trainable parameters

  m.output_dim = 1024;
  CHECK_THAT(error_of([&] { make_audio_encoder(Domain::music, m, "encoders.music"); }),
             Catch::Contains("expected [2, T', 1024] (encoders.music.output_dim = 1024)"));
  const std::string one = save_audio_module(dir.file("one.pt"), 8,
                                            "def forward(self, waveform):\n"
                                            "    return torch.matmul(waveform.unfold(1, 320, 320), self.proj)\n");
  m.path = one;
  m.output_dim = 8;
  CHECK_THAT(error_of([&] { make_audio_encoder(Domain::music, m, "encoders.music"); }),
             Catch::Contains("forward takes 1 input(s) (waveform: Tensor), a music encoder needs forward(waveform: "
                             "Tensor[B, N] float32, lengths: Tensor[B] int64)"));
  const std::string flat =
      save_audio_module(dir.file("flat.pt"), 8,
                        "def forward(self, waveform, lengths):\n"
                        "    return torch.matmul(waveform.unfold(1, 320, 320), self.proj).flatten(1)\n");
  m.path = flat;
  CHECK_THAT(error_of([&] { make_audio_encoder(Domain::music, m, "encoders.music"); }),
             Catch::Contains("forward returned [2, 400] for a batch of 2"));
}

TEST_CASE("[encoders] config sections parse with full key paths", "[encoders]") {
  const auto doc = ude2::config::from_string(
      R"({"encoders": {"text": {"kind": "builtin", "transformer": {"layers": 2}},
                       "music": {"front_end": {"n_mels": 64, "fps": 20}},
                       "speech": {"kind": "torchscript", "path": "hubert.pt", "output_dim": 1024}}})",
      "enc.json");
  struct Section {
    EncodersOptions encoders;
  } parsed;
  ude2::config::Reader reader(&doc.json, "", &doc.sources);
  reader.section("encoders", parsed.encoders);
  reader.finish();
  CHECK(parsed.encoders.text.transformer.layers == 2);
  CHECK(parsed.encoders.music.front_end.n_mels == 64);
  CHECK(parsed.encoders.music.front_end.n_mfcc == 20);  // defaults kept
  CHECK(parsed.encoders.speech.front_end.hop_length == 320);
  CHECK(parsed.encoders.speech.kind == "torchscript");
  check(parsed.encoders, "encoders");

  const auto bad = ude2::config::from_string(R"({"encoders": {"music": {"front_end": {"n_mel": 64}}}})", "bad.json");
  ude2::config::Reader r2(&bad.json, "", &bad.sources);
  CHECK_THAT(error_of([&] {
               EncodersOptions e;
               r2.section("encoders", e);
             }),
             Catch::Contains("encoders.music.front_end") && Catch::Contains("n_mel"));
  // The example configs parse and validate.
  for (const char* file : {"configs/encoders/builtin.json", "configs/encoders/pretrained.json"}) {
    INFO(file);
    const auto example = ude2::config::load(file);
    ude2::config::Reader r(&example.json, "", &example.sources);
    EncodersOptions parsed_example;
    r.section("encoders", parsed_example);
    r.finish();
    check(parsed_example, "encoders");
  }

  EncodersOptions e;
  e.text.kind = "clip_torchscript";
  CHECK(error_of([&] { check(e, "model.encoders"); }) ==
        "model.encoders.text.path: required when kind is clip_torchscript (the exported CLIP text tower)");
  e = {};
  e.speech.transformer.heads = 5;
  CHECK(error_of([&] { check(e, "model.encoders"); }) ==
        "model.encoders.speech.transformer: d_model 256 is not divisible by heads 5");
}

TEST_CASE("[encoders] a frozen TorchScript audio encoder caches its outputs by content hash", "[encoders]") {
  ude2::test::TempDir dir("ts-cache");
  const std::string module = save_audio_module(dir.file("hubert.pt"), 8);
  AudioEncoderOptions s = default_speech_options();
  s.kind = "torchscript";
  s.path = module;
  s.output_dim = 8;
  s.frozen = true;
  s.cache = dir.file("cache");
  std::vector<Condition> talk = {audio_condition(Domain::speech, 1.0, 200), audio_condition(Domain::speech, 0.5, 300)};
  ude2::io::write_wav(dir.file("a.wav"), talk[0].waveform, 16000);
  ude2::io::write_wav(dir.file("b.wav"), talk[1].waveform, 16000);
  talk[0].audio_path = dir.file("a.wav");
  talk[1].audio_path = dir.file("b.wav");
  auto enc = make_audio_encoder(Domain::speech, s, "encoders.speech");
  auto* ts = dynamic_cast<ude2::encoders::TorchScriptEncoderImpl*>(enc.get());
  REQUIRE(ts != nullptr);
  const auto first = enc->forward(ptrs(talk));
  CHECK(ts->cache_misses() == 1);
  CHECK(ts->cache_hits() == 0);
  // The second epoch reads the states back: same valid states, same mask, no module run.
  const auto second = enc->forward(ptrs(talk));
  CHECK(ts->cache_hits() == 1);
  REQUIRE(second.mask.sum(1).equal(first.mask.sum(1)));
  for (int64_t b = 0; b < 2; ++b) {
    const int64_t n = first.mask[b].sum().item<int64_t>();
    CHECK(torch::allclose(second.states[b].narrow(0, 0, n), first.states[b].narrow(0, 0, n)));
  }
  // Another encoder file misses; a non-frozen encoder never caches.
  const std::string other = save_audio_module(dir.file("other.pt"), 8);
  s.path = other;
  auto enc2 = make_audio_encoder(Domain::speech, s, "encoders.speech");
  enc2->forward(ptrs(talk));
  CHECK(dynamic_cast<ude2::encoders::TorchScriptEncoderImpl*>(enc2.get())->cache_misses() == 1);
  s.frozen = false;
  auto trainable = make_audio_encoder(Domain::speech, s, "encoders.speech");
  trainable->forward(ptrs(talk));
  trainable->forward(ptrs(talk));
  CHECK(dynamic_cast<ude2::encoders::TorchScriptEncoderImpl*>(trainable.get())->cache_hits() == 0);
}
