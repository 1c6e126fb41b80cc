// The official code's generation loops, as sample.schedule "official" (networks/ude/ude_model.py:
// generate_text_to_motion, generate_audio_to_motion, generate_speech_to_motion; demo.py's decoding), read from the
// official code and written here:
//   text: the condition encoded once; from SOS, up to `text_tokens` (54 in demo.py) tokens, the first a motion
//     code, then until the first special token (SOS, EOS or PAD) the lead part draws;
//   music and speech, every part on its own (its own tokens, the same audio): the first `block_frames` (160)
//     frames' audio, int(160 * 16000 / 30) samples, encoded; from SOS, block_frames / 4 = 40 motion codes; then,
//     for m = 1 .. int(N * 30 / 16000) // 4 - 1 while the audio window starting at int(m * 16000 / 30) is whole,
//     that window encoded and one code from the last 40 tokens (no SOS, positions from 0). The window moves one
//     motion frame per token where a token spans four: the official code's choice, kept;
//   decoding: text and music through the tokenizer in one pass over all tokens, speech through
//     tokenizers::seqvq_decode_long (40-token windows every 128 frames) when the tokenizer is the official one;
//     the torso's first frame then at the origin (apply_inverse_translation).
// Every step recomputes the decoder over its condition and tokens, as the official loop does (the condition
// changes at every step); generation inside the first block uses the KV cache.
#pragma once

#include <string>

#include "generator/synthesis.h"

namespace ude2::generator {

// options.schedule == "official": one clip per sample. UserError as synthesize().
SynthesisResult official_synthesize(SynthesisModel& model, const Condition& condition, const std::string& domain,
                                    const SynthesisOptions& options);

}  // namespace ude2::generator
