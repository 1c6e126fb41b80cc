// The released UDE-2 model (github.com/zixiangzhou916/UDE-2, `pretrained_models/`) as ude2 checkpoints:
// `ude2-data import-official --from PRETRAINED_DIR --config config_exp1.yaml --out DIR`.
//
// The config (YAML, read through io/yaml.h) gives every network's architecture (model.vqvae.<task>.<part>.
// {vqencoder, vqdecoder, quantizer}) and the released files (eval.checkpoints.vqvae.<task>.<part>, paths under
// `pretrained_models/`, taken relative to PRETRAINED_DIR). The .pth files are read by io/torch_file.h, never by
// running their pickles. Every tensor is mapped by name onto the ude2 module the config describes and its shape
// checked: a missing, extra or mis-shaped tensor is a UserError naming the file and the key. Entries of a file
// that are not weights (the optimizer state "opt", "epoch", "global_step") are listed in DIR/import.json, not
// imported. Tasks become ude2 domains (t2m text, a2m music, s2m speech), parts ude2 parts (body torso, left
// left_hand, right right_hand).
//
// DIR/tokenizers is a tokenizer set (tokenizers/tokenizer.h) of the official tokenizers: model.architecture
// "seqvq", un-normalised features, no canonical facing. The torso is SMPL's 24 joints (the official 75 channels:
// root translation, then 24 axis-angles); the hands are 12 MANO PCA coefficients, which become SMPL-X finger
// rotations through the SMPL-X model file's hands_components / hands_mean (`smplx_model`, the official code's
// flat_hand_mean = False); without it the hand tokenizers are imported and work on coefficients only.
//
// DIR/generator holds the generator (model.ude, eval.checkpoints.ude: UDEModel's encoder, CrossCondGPT, style_proj
// and special_token_embedding) as ude2's Generator with encoder.architecture "official" and decoder.architecture
// "official_gpt": generator.json (its options) and model.pt; the codebooks come from the tokenizers. The official
// tensors ude2 does not run (the encoder's m_proj, w_proj, m_token, w_token, UDEModel's style MLP, the GPT's causal
// mask buffers, which ude2 rebuilds, and head rows past a hand codebook's K + 3) are listed in import.json.
//
// DIR/prior (model.perception.all, train.checkpoints.perception.all: the official MotionEncoderV1, the entry
// "encoder") is the semantic prior as an evaluator run of kind motion_ae, architecture "official" (evaluators/
// evaluator_models.h), over the official body vector; DIR/finetune.json names it as model.motion_prior.
//
// DIR is written under a temporary name and renamed when everything has been imported.
#pragma once

#include <cstdint>
#include <string>
#include <vector>

#include "core/config.h"
#include "generator/generator.h"
#include "tokenizers/vqvae.h"

namespace ude2::official {

struct ImportOptions {
  std::string from;         // the released pretrained_models folder
  std::string config;       // the official model config (configs/ude/config_exp1.yaml)
  std::string out;          // the directory to write (must not exist)
  std::string smplx_model;  // SMPLX_NEUTRAL.npz (optional): MANO's hand PCA for the hand tokenizers
  std::string manifest;     // instead of the released files: their tensor names, dtypes and shapes (JSON written by
                            // scripts/official_fixtures.py), imported with random weights (seeded by `seed`)
  uint64_t seed = 1;        // manifest: the random weights' seed
  // The pretrained encoders as TorchScript files of ude2's contracts (encoders/encoders.h; written by
  // scripts/export_encoders.py: CLIP ViT-B/32's text tower, MTR, HuBERT-large ls960-ft). With one for every
  // domain of the generator's heads, DIR is also a ude2 generator run (DIR/checkpoints/step-00000000) that
  // ude2-generate and ude2-eval load.
  std::string text_encoder, music_encoder, speech_encoder;
  double music_frame_rate = 50.0;   // states per second of the music encoder's file
  double speech_frame_rate = 50.0;  // of the speech encoder's (HuBERT: 50)
};

struct ImportedFile {
  std::string what;                   // e.g. "tokenizer s2m/body"
  std::string path;                   // the .pth file
  std::string sha256;                 // of the file
  int64_t tensors = 0;                // tensors imported
  int64_t values = 0;                 // their elements
  std::vector<std::string> left_out;  // top-level entries that are not weights ("opt", "epoch", ...)
};

struct ImportReport {
  std::string out;
  std::vector<ImportedFile> files;
  bool hands_as_rotations = false;        // an SMPL-X model file gave the hands' PCA basis
  std::vector<std::string> not_imported;  // official tensors ude2 does not run, with why
  std::string prior;                      // the motion prior's evaluator run ("" when the config names none)
  std::string checkpoint;                 // the generator run's checkpoint ("" without the encoders' files)
  std::string no_checkpoint_reason;       // why there is none
};

// Import everything the config names. UserError (exit 2) for anything missing, extra, mis-shaped or unreadable.
ImportReport import_official(const ImportOptions& options);

// The Generator of DIR/generator (generator.json + model.pt), in eval mode. UserError naming the file otherwise.
generator::Generator load_imported_generator(const std::string& dir);

// The ude2 options of one official tokenizer section (model.vqvae.<task>.<part>); `where` is its key path.
tokenizers::VqVaeOptions seqvq_options(const Json& section, const std::string& where);

// The ude2 name of an official tokenizer tensor (the key inside "<part>_vqencoder" / "_vqdecoder" /
// "_quantizer"), and back; "" when the name has no counterpart.
std::string tokenizer_tensor_name(const std::string& module, const std::string& key, const std::string& decoder);
std::string official_tensor_name(const std::string& ude2_name, const std::string& decoder, std::string& module);

}  // namespace ude2::official
