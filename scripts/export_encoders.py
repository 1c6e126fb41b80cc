#!/usr/bin/env python3
"""Export pre-trained modality encoders to the TorchScript files ude2 loads (src/encoders/encoders.h).

Run it in a Python environment of your own that has torch and the model packages (nothing here is needed
to build or test ude2, which never downloads anything). Each export traces a thin wrapper with exactly the
contract below, reloads the file and checks it against the eager model, then prints the config section.

Contract (checked by ude2 when the file is loaded: a wrong signature or shape is a one-line error naming the
file and the config key):

  text   (encoders.text.kind = "clip_torchscript"):
      forward(ids: Tensor[B, 77] int64) -> Tensor[B, 77, output_dim] float32
      ids are CLIP BPE ids exactly as clip.tokenize gives them (ude2's ClipTokenizer, start 49406, end 49407,
      zero padding); the output is the text transformer's last hidden states after ln_final (ViT-B/32: 512),
      valid up to and including the end-of-text position (CLIP's causal mask).

  speech (encoders.speech.kind = "torchscript") and music (encoders.music.kind = "torchscript"):
      forward(waveform: Tensor[B, N] float32, lengths: Tensor[B] int64) -> Tensor[B, T', output_dim] float32
      waveform is mono 16 kHz in [-1, 1], zero-padded after each clip's `lengths[b]` samples; the output has
      `frame_rate` states per second (ude2 masks state t of clip b when t >= ceil(lengths[b] * frame_rate / 16000)).
      HuBERT: 50 states/s, 1024 wide for large (768 for base).

Preprocessing inside the exported module. The official UDE-2 code (networks/ude/hubert_model.py) runs
facebook/hubert-large-ls960-ft through its Wav2Vec2Processor: each waveform it is given (one training window, or
one generation window) is normalised to zero mean and unit variance over its own samples (the processor's
do_normalize; (x - mean) / sqrt(var + 1e-7)), and the speech states are the last hidden states of the HuBERT
encoder (HubertForCTC's hidden_states[-1], which is HubertModel's last_hidden_state). `hubert` exports that model by
default and puts the same normalisation in the module, over the valid samples of each row (`lengths[b]`), padded
samples set to 0 (the processor's padding_value), because ude2 hands the module raw waveforms. `music` does the same
with MERT's own feature extractor (resampling to its sampling rate first, as MERT's model card does). Both read
do_normalize, the sampling rate and whether an attention mask is passed from the model's own preprocessor config at
export time and print what they applied; `--normalize on|off` overrides do_normalize.

The music encoder. The paper uses MTR (Doh et al., a music-text joint embedding); it has no packaged release that
loads by name, so `music` exports MERT-v1-95M (m-a-p, a public self-supervised music encoder on the same kind of
audio) as the stand-in: it works at 24 kHz (the wrapper resamples inside, then normalises as MERT's feature
extractor does), 75 states/s, 768 wide. The official UDE-2 code uses MTR as well (networks/ude/music_encoder.py on
16 kHz 128-bin mel spectrograms, configs/ude/config_exp1.yaml), with weights of its own. The paper-scale
generator config and the AIST++ MDSC evaluator config both read it from models/music.pt at 75 states/s. A user
with MTR's own code wraps its audio tower to the contract and exports it with `module` to the same file (and sets
output_dim / frame_rate to its values).

Usage:
  python3 scripts/export_encoders.py clip   --out models/clip_text.pt [--model ViT-B/32]
  python3 scripts/export_encoders.py hubert --out models/hubert.pt    [--model facebook/hubert-large-ls960-ft]
                                            [--normalize auto|on|off]
  python3 scripts/export_encoders.py music  --out models/music.pt     [--model m-a-p/MERT-v1-95M]
                                            [--normalize auto|on|off]
  python3 scripts/export_encoders.py module --out models/x.pt --kind speech --factory pkg.mod:make --output-dim 768
      (--factory names a function returning an nn.Module that already follows the audio contract)
  python3 scripts/export_encoders.py random --out F.pt --kind text|music|speech --output-dim D [--frame-rate R]
                                            [--seed S] [--probe DIR]
      a randomly initialised module of the contract (needs only torch: the tests use it to prove the contract
      across the language boundary, and it lets the paper configs run before real weights are at hand);
      --probe writes DIR/input.npy (and DIR/lengths.npy for audio) and DIR/output.npy: the module's output on a
      fixed input, computed here, for the loader on the other side to reproduce
"""
import argparse
import json
import sys


def _torch():
    try:
        import torch
    except ImportError:
        sys.exit("export_encoders.py needs PyTorch in this Python environment (pip install torch)")
    return torch


def _check_and_report(torch, module, path, inputs, kind, output_dim, frame_rate=None):
    """Trace `module` on `inputs`, save, reload, compare with eager, print the config section."""
    import os
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    module.eval()
    with torch.no_grad():
        eager = module(*inputs)
        traced = torch.jit.trace(module, inputs, check_trace=False)
        traced.save(path)
        loaded = torch.jit.load(path)
        again = loaded(*inputs)
    if eager.dim() != 3 or eager.shape[0] != inputs[0].shape[0] or eager.shape[2] != output_dim:
        sys.exit(f"{path}: the wrapper returned {tuple(eager.shape)}, expected [B, T', {output_dim}]")
    err = (eager - again).abs().max().item()
    if err > 1e-4:
        sys.exit(f"{path}: the reloaded TorchScript differs from the eager model by {err:g}")
    section = {"kind": "clip_torchscript" if kind == "text" else "torchscript", "path": path,
               "output_dim": output_dim, "frozen": True}
    if frame_rate is not None:
        section["frame_rate"] = frame_rate
    print(f"wrote {path}: output {tuple(eager.shape)}, reload max difference {err:.2e}")
    print(json.dumps({"encoders": {kind: section}}, indent=2))


def export_clip(args):
    torch = _torch()
    try:
        import clip  # OpenAI's package (pip install git+https://github.com/openai/CLIP)
        model, _ = clip.load(args.model or "ViT-B/32", device="cpu", jit=False)
        tokenize = clip.tokenize
    except ImportError:
        try:
            import open_clip
        except ImportError:
            sys.exit("install OpenAI's clip package or open_clip_torch")
        name = args.model or "ViT-B-32"
        model, _, _ = open_clip.create_model_and_transforms(name, pretrained="openai")
        tokenize = open_clip.get_tokenizer(name)

    class TextTower(torch.nn.Module):
        def __init__(self, m):
            super().__init__()
            self.token_embedding = m.token_embedding
            self.positional_embedding = m.positional_embedding
            self.transformer = m.transformer
            self.ln_final = m.ln_final
            # open_clip keeps the causal mask as a buffer and passes it to its transformer; OpenAI's CLIP
            # builds it into each residual block, so its transformer takes none.
            self.pass_mask = hasattr(m, "attn_mask")
            if self.pass_mask:
                self.register_buffer("attn_mask", m.attn_mask, persistent=False)
            self.batch_first = getattr(m.transformer, "batch_first", False)

        def forward(self, ids):
            x = self.token_embedding(ids).float() + self.positional_embedding.float()
            if not self.batch_first:
                x = x.permute(1, 0, 2)
            x = self.transformer(x, attn_mask=self.attn_mask) if self.pass_mask else self.transformer(x)
            if not self.batch_first:
                x = x.permute(1, 0, 2)
            return self.ln_final(x).float()

    tower = TextTower(model.float())
    ids = tokenize(["a person walks forward", "a photo of a cat"]).long()
    width = model.ln_final.normalized_shape[0]
    _check_and_report(torch, tower, args.out, (ids,), "text", width)


def _preprocessing(name, normalize, default_rate, trust_remote_code=False):
    """do_normalize, sampling rate and attention-mask use of the model's own feature extractor (its preprocessor
    config), with `normalize` ("auto", "on", "off") overriding do_normalize. Without a loadable config, "auto"
    stops; "on" / "off" go on at `default_rate` with an attention mask, saying so."""
    try:
        from transformers import Wav2Vec2FeatureExtractor
    except ImportError:
        sys.exit("install transformers (Wav2Vec2FeatureExtractor)")
    try:
        fe = Wav2Vec2FeatureExtractor.from_pretrained(name, trust_remote_code=trust_remote_code)
    except Exception as e:  # no preprocessor config: do not guess do_normalize
        if normalize == "auto":
            sys.exit(f"{name}: its feature extractor config did not load ({e}); pass --normalize on|off")
        print(f"{name}: no feature extractor config ({e}); normalize {normalize}, {default_rate} Hz, attention mask")
        return normalize == "on", default_rate, True
    do_normalize = bool(getattr(fe, "do_normalize", False)) if normalize == "auto" else normalize == "on"
    rate = int(getattr(fe, "sampling_rate", 16000))
    use_mask = bool(getattr(fe, "return_attention_mask", True))
    print(f"{name}: do_normalize {do_normalize} (preprocessor config: {getattr(fe, 'do_normalize', None)}), "
          f"sampling rate {rate} Hz, attention mask {use_mask}")
    return do_normalize, rate, use_mask


def _utterance_norm(torch):
    """Wav2Vec2FeatureExtractor's zero-mean unit-variance normalisation as a traceable module: per row over its first
    lengths[b] samples, (x - mean) / sqrt(var + 1e-7) with the population variance, samples past lengths[b] set to 0
    (the extractor's padding_value). Statistics in float64."""

    class UtteranceNorm(torch.nn.Module):
        def forward(self, waveform, lengths):
            steps = torch.arange(waveform.shape[1], device=waveform.device).unsqueeze(0)
            valid = (steps < lengths.unsqueeze(1)).to(torch.float64)
            count = valid.sum(1, keepdim=True).clamp(min=1.0)
            x = waveform.to(torch.float64)
            mean = (x * valid).sum(1, keepdim=True) / count
            var = (((x - mean) * valid) ** 2).sum(1, keepdim=True) / count
            return ((x - mean) / torch.sqrt(var + 1e-7) * valid).to(waveform.dtype)

    return UtteranceNorm()


def _states_per_second(config, rate, fallback):
    """Encoder states per second: the sampling rate over the product of the conv feature extractor's strides."""
    strides = getattr(config, "conv_stride", None)
    if not strides:
        return fallback
    hop = 1
    for s in strides:
        hop *= int(s)
    return rate / hop


def export_hubert(args):
    torch = _torch()
    try:
        from transformers import HubertModel
    except ImportError:
        sys.exit("install transformers (HubertModel)")
    # The official UDE-2 speech encoder (configs/ude/config_exp1.yaml); HubertModel loads the encoder of its
    # HubertForCTC checkpoint, whose last hidden state is the official hidden_states[-1] (the CTC head is unused).
    name = args.model or "facebook/hubert-large-ls960-ft"
    model = HubertModel.from_pretrained(name, torchscript=True).float()
    do_normalize, rate, use_mask = _preprocessing(name, args.normalize, 16000)
    if rate != 16000:
        sys.exit(f"{name}: its feature extractor expects {rate} Hz; the speech contract is 16 kHz")

    class Speech(torch.nn.Module):
        def __init__(self, m):
            super().__init__()
            self.m = m
            self.norm = _utterance_norm(torch)
            self.do_normalize = do_normalize
            self.use_mask = use_mask

        def forward(self, waveform, lengths):
            x = self.norm(waveform, lengths) if self.do_normalize else waveform
            if not self.use_mask:
                return self.m(x)[0]
            steps = torch.arange(x.shape[1], device=x.device).unsqueeze(0)
            mask = (steps < lengths.unsqueeze(1)).long()
            return self.m(x, attention_mask=mask)[0]

    wave = torch.randn(2, 32000) * 0.1
    lengths = torch.tensor([32000, 20000])
    _check_and_report(torch, Speech(model), args.out, (wave, lengths), "speech", model.config.hidden_size,
                      _states_per_second(model.config, 16000, 50.0))


def export_music(args):
    torch = _torch()
    try:
        import torchaudio
        from transformers import AutoModel
    except ImportError:
        sys.exit("install transformers and torchaudio (MERT needs trust_remote_code)")
    name = args.model or "m-a-p/MERT-v1-95M"
    model = AutoModel.from_pretrained(name, trust_remote_code=True, torchscript=True).float()
    do_normalize, rate, use_mask = _preprocessing(name, args.normalize, 24000, trust_remote_code=True)

    class Music(torch.nn.Module):
        def __init__(self, m):
            super().__init__()
            self.m = m
            self.norm = _utterance_norm(torch)
            self.do_normalize = do_normalize
            self.use_mask = use_mask
            self.rate = rate

        def forward(self, waveform, lengths):
            x = waveform
            n = lengths
            if self.rate != 16000:  # MERT-v1 works at 24 kHz: resample, then normalise as its processor would
                x = torchaudio.functional.resample(waveform, 16000, self.rate)
                n = (lengths * self.rate) // 16000
            if self.do_normalize:
                x = self.norm(x, n)
            if not self.use_mask:
                return self.m(x)[0]
            steps = torch.arange(x.shape[1], device=x.device).unsqueeze(0)
            mask = (steps < n.unsqueeze(1)).long()
            return self.m(x, attention_mask=mask)[0]

    wave = torch.randn(2, 32000) * 0.1
    lengths = torch.tensor([32000, 20000])
    _check_and_report(torch, Music(model), args.out, (wave, lengths), "music", model.config.hidden_size,
                      _states_per_second(model.config, rate, 75.0))


def export_module(args):
    torch = _torch()
    import importlib
    mod_name, _, fn = args.factory.partition(":")
    module = getattr(importlib.import_module(mod_name), fn)()
    if args.kind == "text":
        ids = torch.zeros(2, 77, dtype=torch.long)
        ids[:, 0], ids[:, 1], ids[:, 2] = 49406, 320, 49407
        _check_and_report(torch, module, args.out, (ids,), "text", args.output_dim)
    else:
        wave = torch.randn(2, 32000) * 0.1
        _check_and_report(torch, module, args.out, (wave, torch.tensor([32000, 20000])), args.kind, args.output_dim,
                          args.frame_rate)


def random_module(torch, kind, output_dim, frame_rate, seed):
    """A small randomly initialised module that follows the `kind` contract exactly."""
    torch.manual_seed(seed)
    width = 32

    class Text(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.embed = torch.nn.Embedding(49408, width)
            self.position = torch.nn.Parameter(torch.randn(77, width) * 0.1)
            self.mix = torch.nn.Linear(width, width)
            self.out = torch.nn.Linear(width, output_dim)

        def forward(self, ids):
            x = self.embed(ids) + self.position
            # causal running mean, as CLIP's states depend only on the tokens up to each position
            steps = torch.arange(1, ids.shape[1] + 1, dtype=x.dtype).view(1, -1, 1)
            x = torch.cumsum(torch.tanh(self.mix(x)), dim=1) / steps
            return self.out(x)

    class Audio(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.hop = int(round(16000 / frame_rate))
            self.frame = torch.nn.Linear(self.hop, width)
            self.out = torch.nn.Linear(width, output_dim)

        def forward(self, waveform, lengths):
            b, n = waveform.shape
            t = (n + self.hop - 1) // self.hop
            padded = torch.nn.functional.pad(waveform, (0, t * self.hop - n))
            steps = torch.arange(t * self.hop).unsqueeze(0)
            padded = padded * (steps < lengths.unsqueeze(1)).to(padded.dtype)
            frames = padded.view(b, t, self.hop)
            return self.out(torch.tanh(self.frame(frames)))

    return Text() if kind == "text" else Audio()


def export_random(args):
    torch = _torch()
    module = random_module(torch, args.kind, args.output_dim, args.frame_rate, args.seed)
    if args.kind == "text":
        ids = torch.zeros(2, 77, dtype=torch.long)
        ids[0, :4] = torch.tensor([49406, 320, 2533, 49407])
        ids[1, :3] = torch.tensor([49406, 1929, 49407])
        inputs = (ids,)
        _check_and_report(torch, module, args.out, inputs, "text", args.output_dim)
    else:
        gen = torch.Generator().manual_seed(args.seed + 1)
        wave = torch.randn(2, 16000, generator=gen) * 0.1
        inputs = (wave, torch.tensor([16000, 9000]))
        _check_and_report(torch, module, args.out, inputs, args.kind, args.output_dim, args.frame_rate)
    if args.probe:
        import os
        import numpy
        os.makedirs(args.probe, exist_ok=True)
        loaded = torch.jit.load(args.out)
        with torch.no_grad():
            out = loaded(*inputs)
        numpy.save(os.path.join(args.probe, "input.npy"), inputs[0].numpy())
        if len(inputs) > 1:
            numpy.save(os.path.join(args.probe, "lengths.npy"), inputs[1].numpy())
        numpy.save(os.path.join(args.probe, "output.npy"), out.numpy())
        print(f"wrote the probe {args.probe}/input.npy -> output.npy {tuple(out.shape)}")


def main():
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="what", required=True)
    for name in ("clip", "hubert", "music", "module", "random"):
        s = sub.add_parser(name)
        s.add_argument("--out", required=True, help="TorchScript file to write")
        if name != "random":
            s.add_argument("--model", default=None, help="model name for the package that provides it")
        if name in ("hubert", "music"):
            s.add_argument("--normalize", choices=["auto", "on", "off"], default="auto",
                           help="zero-mean unit-variance normalisation of each waveform inside the module (auto: "
                                "the model's preprocessor config do_normalize)")
        if name == "module":
            s.add_argument("--factory", required=True, help="module:function returning an nn.Module")
        if name in ("module", "random"):
            s.add_argument("--kind", required=True, choices=["text", "music", "speech"])
            s.add_argument("--output-dim", type=int, required=True)
            s.add_argument("--frame-rate", type=float, default=50.0)
        if name == "random":
            s.add_argument("--seed", type=int, default=1)
            s.add_argument("--probe", default=None, help="folder for input.npy / output.npy")
    args = p.parse_args()
    {"clip": export_clip, "hubert": export_hubert, "music": export_music, "module": export_module,
     "random": export_random}[args.what](args)


if __name__ == "__main__":
    main()
