#!/usr/bin/python3
"""Fixtures that prove ude2's import of the released UDE-2 model equal to the official code.

  /usr/bin/python3 scripts/official_fixtures.py --official CHECKOUT --out tests/data/official [--seed 1]

CHECKOUT is a checkout of github.com/zixiangzhou916/UDE-2 (its Python files are enough). This script imports the
official modules from there (none of that code enters ude2), builds them at small widths with random weights,
saves them in the released folder layout (OUT/pretrained_models/...) with a config of config_exp1.yaml's shape
(OUT/config.yaml), and records what the official code computes on fixed random inputs (OUT/cases/*.npy, listed in
OUT/cases.json). The CTest entry "official_equivalence" imports OUT with `ude2-data import-official` and requires
ude2 to compute the same. Nothing of these values is written in ude2's code: run this again with another --seed
or other widths and the test must still pass.

Tokenizers (networks/ude/seqvq.py, demo.py):
  encode: VQEncoderV1 on demo.py's motion_preprocess (root offsets, off[0] = 0) then Quantizer.map2index;
  decode: Quantizer.get_codebook_entry then VQDecoderV1/V2/V3 (demo.py's decode_tokens without the +3 of its ids);
  demo: decode then apply_inverse_translation (t2m, a2m) or decode_tokens_long(seg_len 40, step 128) then
        apply_inverse_translation (s2m), on a long random token sequence.
The U-Net of VQDecoderV2 is fixed at [256, 512, 1024] in the official code; the config carries a key
`unet_channels` (which the official constructors ignore as an unknown keyword) and this script rebuilds
`convs_2` with the official UNet class at those widths, so the fixtures stay small.
"""
import argparse
import json
import os
import re
import sys
import types

import numpy as np
import torch

# Kept small: the fixtures are committed. Each entry is the config_exp1.yaml section it stands for.
WIDTHS = {
    "code": 16,          # e_dim and the encoder's last channel
    "codes_body": 40,    # n_e of the torso codebooks (1024 released)
    "codes_hand": 24,    # n_e of the hand codebooks (512 released)
    "enc": [12, 16],     # VQEncoderV1 channels ([512, 512] released)
    "dec_body": [20, 20, 75],  # VQDecoderV2/V3 channels ([1024, 1024, 75] released)
    "dec_hand": [16, 12, 12],  # VQDecoderV1 channels ([512, 256, 12] released)
    "unet": [8, 12, 16],       # VQDecoderV2's UNet ([256, 512, 1024] in the official code)
    "v3_ffn": 24,              # VQDecoderV3 hidden_dims (2048 released)
    "d": 32,                   # the generator's d_model / d_latent (512 released)
    "enc_inner": 48,           # EncoderModel d_inner (1024)
    "enc_layers": 2,           # EncoderModel n_layers (8)
    "heads": 4,                # n_head of the encoder and the GPT (8)
    "max_seq": 40,             # EncoderModel max_seq_length (128)
    "positions": 96,           # CrossCondGPTBase n_positions (1024)
    "block": 48,               # block_size: the causal mask's size (160)
    "base_layers": 2,          # CrossCondGPTBase n_layers (6)
    "head_layers": 1,          # CrossCondGPTHead n_layers (2)
    "d_text": 10, "d_audio": 12, "d_speech": 14,  # the pretrained encoders' widths (512, 256, 1024)
    "speech_frames": 24,       # feature frames of the speech stand-in (HuBERT: 50 per second)
    "music_frames": 20,        # feature frames of the music stand-in
}


def import_official(checkout):
    """The official modules, imported from the checkout (tqdm, a progress bar demo.py imports, stubbed)."""
    if not os.path.isfile(os.path.join(checkout, "networks", "ude", "seqvq.py")):
        sys.exit(f"error: {checkout}: not a checkout of zixiangzhou916/UDE-2 (no networks/ude/seqvq.py)")
    sys.path.insert(0, os.path.abspath(checkout))
    if "tqdm" not in sys.modules:
        stub = types.ModuleType("tqdm")
        stub.tqdm = lambda x, **kwargs: x
        sys.modules["tqdm"] = stub
    os.chdir(checkout)  # demo.py and the networks package import by paths relative to the checkout
    import demo
    import networks.ude.seqvq as seqvq
    return demo, seqvq


def tokenizer_config(part):
    w = WIDTHS
    hand = part != "body"
    enc = {"arch_path": ".ude.seqvq", "arch_name": "VQEncoderV1", "input_size": 12 if hand else 75,
           "channels": list(w["enc"]), "n_down": 2, "hidden_dim": 1024 if hand else 2048, "num_layers": 2,
           "num_heads": 4, "dropout": 0.1, "activation": "gelu"}
    quant = {"arch_path": ".ude.seqvq", "arch_name": "Quantizer", "n_e": w["codes_hand" if hand else "codes_body"],
             "e_dim": w["code"], "beta": 1.0}
    return enc, quant


def decoder_config(version, part):
    w = WIDTHS
    dec = {"arch_path": ".ude.seqvq", "arch_name": "VQDecoder" + version.upper(), "input_size": w["code"],
           "channels": list(w["dec_hand"] if part != "body" else w["dec_body"]), "n_resblk": 3, "n_up": 2,
           "activation": "gelu"}
    if version == "v2":
        dec["unet_channels"] = list(w["unet"])
    if version == "v3":
        dec.update({"hidden_dims": w["v3_ffn"], "num_layers": 2, "num_heads": 4, "dropout": 0.1})
    return dec


TOKENIZERS = [  # (domain, part, decoder version, released file)
    ("t2m", "body", "v2", "vqvae/t2m/vqvae_best.pth"),
    ("a2m", "body", "v2", "vqvae/a2m/vqvae_best.pth"),
    ("s2m", "body", "v3", "vqvae/s2m/vqvae_body_best.pth"),
    ("s2m", "left", "v1", "vqvae/s2m/vqvae_left_best.pth"),
    ("s2m", "right", "v1", "vqvae/s2m/vqvae_right_best.pth"),
]


def build_tokenizer(seqvq, confs):
    models = {}
    for key, conf in confs.items():
        models[key] = getattr(seqvq, conf["arch_name"])(**conf)
    if "unet_channels" in confs["vqdecoder"]:
        out = confs["vqdecoder"]["channels"][-1]
        models["vqdecoder"].convs_2 = seqvq.UNet(inp_channel=out * 2, out_channel=out,
                                                 channels=confs["vqdecoder"]["unet_channels"])
    for m in models.values():
        m.eval()
    return models


def random_motion(gen, frames, features):
    if features == 12:
        return torch.randn(1, frames, features, generator=gen) * 0.8
    trans = torch.cumsum(torch.randn(1, frames, 3, generator=gen) * 0.03, dim=1) + torch.tensor([0.2, 0.9, -0.1])
    pose = torch.randn(1, frames, features - 3, generator=gen) * 0.4
    return torch.cat([trans, pose], dim=-1)


def write_tokenizers(demo, seqvq, out, gen, cases):
    host = demo.DEMO.__new__(demo.DEMO)  # the demo's methods on our models, without its setup
    host.device = torch.device("cpu")
    host.models = {}
    config = {}
    files = {}
    file_models = {}
    for domain, part, version, rel in TOKENIZERS:
        enc, quant = tokenizer_config(part)
        confs = {"vqencoder": enc, "vqdecoder": decoder_config(version, part), "quantizer": quant}
        config.setdefault(domain, {})[part] = confs
        models = build_tokenizer(seqvq, confs)
        with torch.no_grad():  # a codebook spread like the encoder's outputs, so codes are not all one
            models["quantizer"].embedding.weight.normal_(0.0, 1.0, generator=gen)
        for key, m in models.items():
            host.models[f"{domain}_{part}_{key}"] = m
        # copies: the optimizer step of training_state must not move the weights the outputs were recorded with
        files.setdefault(rel, {}).update({f"{part}_{k}": {n: t.clone() for n, t in m.state_dict().items()}
                                          for k, m in models.items()})
        file_models.setdefault(rel, []).extend(models.values())
        record_tokenizer(host, domain, part, confs, out, gen, cases)
    for rel, state in files.items():
        path = os.path.join(out, "pretrained_models", rel)
        os.makedirs(os.path.dirname(path), exist_ok=True)
        # The optimizer state in two of the files (one per format), to keep the fixtures small.
        state.update(training_state(file_models[rel], with_optimizer=rel.endswith(("t2m/vqvae_best.pth",
                                                                                   "left_best.pth"))))
        # t2m in torch's legacy format, the others in the zip format: the importer reads both
        torch.save(state, path, _use_new_zipfile_serialization=not rel.startswith("vqvae/t2m"))
    write_bad_files(out)
    return config, host


def training_state(models, with_optimizer):
    """What modules/vqvae/trainer.py saves beside the weights: the optimizer ("opt"), epoch, global step."""
    if not with_optimizer:
        return {"epoch": 7, "global_step": 1234}
    params = [p for m in models for p in m.parameters()]
    before = [p.detach().clone() for p in params]
    opt = torch.optim.Adam(params, lr=1e-4)
    loss = sum((p.float() ** 2).sum() for p in params)
    loss.backward()
    opt.step()
    opt.zero_grad()
    with torch.no_grad():  # the step only fills the optimizer's state; the weights stay those recorded
        for p, b in zip(params, before):
            p.copy_(b)
    return {"opt": opt.state_dict(), "epoch": 7, "global_step": 1234}


def write_bad_files(out):
    """Released files broken in the ways the importer must refuse (ude2's tests/test_official_import.cpp)."""
    src = os.path.join(out, "pretrained_models", "vqvae", "s2m", "vqvae_left_best.pth")
    bad = os.path.join(out, "bad")
    os.makedirs(bad, exist_ok=True)
    state = torch.load(src)
    renamed = dict(state)
    renamed["left_vqdecoder"] = {(k + "_renamed" if k == "main.0.model.0.weight" else k): v
                                 for k, v in state["left_vqdecoder"].items()}
    torch.save(renamed, os.path.join(bad, "renamed.pth"))
    shaped = dict(state)
    shaped["left_quantizer"] = {"embedding.weight": state["left_quantizer"]["embedding.weight"][:-1].clone()}
    torch.save(shaped, os.path.join(bad, "wrong_shape.pth"))
    dropped = dict(state)
    dropped["left_vqencoder"] = {k: v for k, v in state["left_vqencoder"].items() if k != "main.2.model.2.bias"}
    torch.save(dropped, os.path.join(bad, "missing.pth"))


def save(out, name, array):
    os.makedirs(os.path.join(out, "cases"), exist_ok=True)
    np.save(os.path.join(out, "cases", name + ".npy"), np.ascontiguousarray(array))
    return "cases/" + name + ".npy"


@torch.no_grad()
def record_tokenizer(host, domain, part, confs, out, gen, cases):
    features = confs["vqencoder"]["input_size"]
    n_e = confs["quantizer"]["n_e"]
    name = f"{domain}_{part}"
    motion = random_motion(gen, 48, features)
    inp = host.motion_preprocess(motion)["inp"]
    latent = host.models[f"{name}_vqencoder"](inp)
    codes = host.models[f"{name}_quantizer"].map2index(latent).reshape(1, -1)
    decoded = host.decode_tokens(tokens=codes + 3, cat_name=domain, part_name=part)
    case = {"kind": "tokenizer", "domain": domain, "part": part, "features": features,
            "motion": save(out, name + "_motion", motion[0].numpy()),
            "codes": save(out, name + "_codes", codes[0].numpy().astype(np.int64)),
            "decoded": save(out, name + "_decoded", decoded[0].numpy())}
    long_tokens = torch.randint(0, n_e, (1, 100), generator=gen)
    if domain == "s2m":
        long_motion = host.decode_tokens_long(tokens=long_tokens + 3, seg_len=40, step_size=32 * 4,
                                              cat_name=domain, part_name=part)
        case["demo_schedule"] = "decode_tokens_long 40 128"
    else:
        long_motion = host.decode_tokens(tokens=long_tokens + 3, cat_name=domain, part_name=part)
        case["demo_schedule"] = "decode_tokens"
    demo_motion = host.apply_inverse_translation(inp_motion=long_motion, init_trans=torch.zeros(1, 1, 3))
    case["demo_tokens"] = save(out, name + "_demo_tokens", long_tokens[0].numpy().astype(np.int64))
    case["demo_motion"] = save(out, name + "_demo_motion", demo_motion[0].numpy())
    cases.append(case)


def ude_config():
    """model.ude of config_exp1.yaml at the fixture's widths (pretrained encoders left out: stand-ins below)."""
    w = WIDTHS
    d = w["d"]
    head = {"arch_path": ".ude.cross_cond_gpt", "arch_name": "CrossCondGPTHead", "d_model": d, "d_latent": d,
            "n_tokens": w["codes_body"] + 3, "n_positions": w["positions"], "drop": 0.1, "block_size": w["block"],
            "attn_pdrop": 0.1, "resid_pdrop": 0.1, "n_layers": w["head_layers"], "n_head": w["heads"]}
    return {
        "arch_name": "UDEModel", "arch_path": ".ude.ude_model", "d_embed": w["code"], "trainable": [],
        "encoder": {"arch_path": ".ude.cond_transformer", "arch_name": "EncoderModel", "max_seq_length": w["max_seq"],
                    "d_audio": w["d_audio"], "d_text": w["d_text"], "d_speech": w["d_speech"], "d_word": 8,
                    "n_emo": 8, "n_ids": 30, "d_model": d, "d_inner": w["enc_inner"], "n_head": w["heads"],
                    "n_layers": w["enc_layers"], "dropout": 0.1},
        "decoder": {"d_model": d, "d_latent": d, "n_mlp": 1, "l_latent": 1},
        "gpt": {"arch_name": "CrossCondGPT", "arch_path": ".ude.cross_cond_gpt",
                "gpt_base": {"arch_name": "CrossCondGPTBase", "arch_path": ".ude.cross_cond_gpt",
                             "d_ids_model": w["code"], "d_cond_model": d, "d_latent": d,
                             "n_tokens": w["codes_body"] * 3 + w["codes_hand"] * 2 + 1,
                             "n_positions": w["positions"], "drop": 0.1, "block_size": w["block"],
                             "attn_pdrop": 0.1, "resid_pdrop": 0.1, "n_layers": w["base_layers"], "n_head": w["heads"]},
                "gpt_head": {"t2m": {"body": dict(head)}, "a2m": {"body": dict(head)},
                             "s2m": {"body": dict(head), "left": dict(head), "right": dict(head)}}},
    }


def build_generator(host, out, gen):
    """UDEModel at small widths, its quantizers those of the tokenizers; saved as ude2_best.pth's layout."""
    import networks.ude.ude_model as ude_model
    conf = ude_config()
    model = ude_model.UDEModel(conf)
    with torch.no_grad():  # learned vectors of a trained model's scale rather than N(0, 1) everywhere
        for name, p in model.named_parameters():
            if name.endswith("_token") or name.endswith("pad_embedding"):
                p.mul_(0.2)
        # The hand heads have the torso's n_tokens (1027 released) for 512 hand codes: rows past the hand codes
        # name no code (the official loop would index past the codebook if one won). Zeroed, so none wins.
        for part in ("left", "right"):
            model.decoder.heads["s2m_" + part].head.weight[WIDTHS["codes_hand"] + 3:] = 0.0
    for name, m in host.models.items():
        if name.endswith("_quantizer"):
            model.setup_quantizer(quantizer=m, name="_".join(name.split("_")[:2]))
    model.eval()
    path = os.path.join(out, "pretrained_models", "ude2", "ude2_best.pth")
    os.makedirs(os.path.dirname(path), exist_ok=True)
    torch.save({"model": model.state_dict(), "epoch": 1000}, path)
    return model, conf


@torch.no_grad()
def record_generator(model, out, gen, cases):
    """Teacher-forced logits of every head: SOS and random codes after it, on random pretrained features."""
    w = WIDTHS
    sos = model.special_token_embedding(torch.tensor([model.sos_id])).view(1, 1, -1)
    inputs = {
        "t2m": {"features": torch.randn(1, 77, w["d_text"], generator=gen), "valid": 9},
        "a2m": {"features": torch.randn(1, w["music_frames"], w["d_audio"], generator=gen)},
        "s2m": {"features": torch.randn(1, w["speech_frames"], w["d_speech"], generator=gen),
                "emotion": 3, "speaker": 11},
    }
    for task, parts in (("t2m", ["body"]), ("a2m", ["body"]), ("s2m", ["body", "left", "right"])):
        x = inputs[task]
        if task == "t2m":
            mask = torch.zeros(1, 77, dtype=torch.bool)
            mask[:, :x["valid"]] = True
            glob, seq, cond_mask = model.encoder.encode_text(t_seq=x["features"], t_mask=mask)
        elif task == "a2m":
            mask = torch.ones(1, x["features"].size(1), dtype=torch.bool)
            glob, seq, cond_mask = model.encoder.encode_audio(a_seq=x["features"], a_mask=mask)
        else:
            mask = torch.ones(1, x["features"].size(1), dtype=torch.bool)
            glob, seq, cond_mask = model.encoder.encode_speech(
                s_seq=x["features"], emo=torch.tensor([x["emotion"]]), ids=torch.tensor([x["speaker"]]), s_mask=None)
        cond = torch.cat([model.style_proj(glob), seq], dim=1)
        case = {"kind": "generator_logits", "domain": task,
                "features": save(out, task + "_features", x["features"][0].numpy()),
                "mask": save(out, task + "_mask", mask[0].numpy().astype(np.int64)),
                "aggregate": save(out, task + "_aggregate", glob[0, 0].numpy()),
                "memory": save(out, task + "_memory", cond[0].numpy())}
        for key in ("emotion", "speaker"):
            if key in x:
                case[key] = x[key]
        case["parts"] = {}
        for part in parts:
            n_codes = w["codes_hand" if part != "body" else "codes_body"]
            codes = torch.randint(0, n_codes, (1, 12), generator=gen)
            quantizer = model.quantizers[task + "_" + part]
            embeds = torch.cat([sos, quantizer.get_codebook_entry(codes)], dim=1)
            logits = model.decoder(embeds, cond=cond, cond_mask=cond_mask, type=task, part=part)
            case["parts"][part] = {"codes": save(out, f"{task}_{part}_tf_codes", codes[0].numpy().astype(np.int64)),
                                   "logits": save(out, f"{task}_{part}_tf_logits", logits[0].numpy())}
        cases.append(case)


def write_manifest(seqvq, official, out):
    """The released files' tensors (names, shapes, dtypes) from the official modules built at config_exp1.yaml's
    sizes, without weights: OUT/full/manifest.json, and the sections of config_exp1.yaml the importer reads
    (OUT/full/config_exp1.yaml). `ude2-data import-official --manifest` imports it with random weights."""
    import yaml
    import networks.ude.ude_model as ude_model
    with open(os.path.join(official, "configs", "ude", "config_exp1.yaml")) as f:
        opt = yaml.safe_load(f)
    files = {}
    for task, parts in opt["model"]["vqvae"].items():
        for part, confs in parts.items():
            rel = opt["eval"]["checkpoints"]["vqvae"][task][part].replace("pretrained_models/", "", 1)
            for key, conf in confs.items():
                m = getattr(seqvq, conf["arch_name"])(**conf)
                files.setdefault(rel, {})[f"{part}_{key}"] = describe_state(m.state_dict())
    ude = dict(opt["model"]["ude"])
    ude.pop("pretrained", None)  # CLIP, MTR and HuBERT are exported on their own (scripts/export_encoders.py)
    model = ude_model.UDEModel(ude)
    rel = opt["eval"]["checkpoints"]["ude"].replace("pretrained_models/", "", 1)
    files[rel] = {"model": describe_state(model.state_dict())}
    import networks.perception.motion_vae.model as vae_model
    prior = opt["model"]["perception"]["all"]
    rel = opt["train"]["checkpoints"]["perception"]["all"].replace("pretrained_models/", "", 1)
    files[rel] = {"encoder": describe_state(vae_model.MotionEncoderV1(**prior).state_dict())}
    full = os.path.join(out, "full")
    os.makedirs(full, exist_ok=True)
    with open(os.path.join(full, "manifest.json"), "w") as f:
        json.dump({"format": 1, "built_from": "configs/ude/config_exp1.yaml of the official code",
                   "torch": torch.__version__, "files": files}, f, indent=1, sort_keys=True)
        f.write("\n")
    keep = {"model": {"vqvae": opt["model"]["vqvae"], "ude": opt["model"]["ude"],
                      "perception": opt["model"]["perception"]},
            "train": {"checkpoints": {"perception": opt["train"]["checkpoints"]["perception"]}},
            "eval": {"checkpoints": {"vqvae": opt["eval"]["checkpoints"]["vqvae"],
                                     "ude": opt["eval"]["checkpoints"]["ude"]}}}
    with open(os.path.join(full, "config_exp1.yaml"), "w") as f:
        f.write("# model, train.checkpoints.perception and eval.checkpoints of the official configs/ude/config_exp1.yaml"
                " (what the importer reads)\n")
        yaml.safe_dump(keep, f, sort_keys=False)
    return sum(len(t) for e in files.values() for t in e.values())


def describe_state(state):
    """name -> "float32[512, 75, 4]": the dtype and the shape."""
    return {k: "%s[%s]" % (str(v.dtype).replace("torch.", ""), ", ".join(str(n) for n in v.shape))
            for k, v in state.items()}


STAND_IN_HOPS = {"music": 2560, "speech": 1280}  # samples per state: 6.25 and 12.5 states per second


def write_stand_in_encoders(out, gen):
    """Stand-ins for MTR and HuBERT as TorchScript files of ude2's audio contract (forward(waveform [B, N],
    lengths [B]) -> [B, N // hop, width]), the file a user gives ude2 and what the official loop calls here as its
    audio and speech encoders. Frames of `hop` samples through a random Linear and tanh."""

    class StandIn(torch.nn.Module):
        def __init__(self, hop, width):
            super().__init__()
            self.hop = hop
            self.proj = torch.nn.Linear(hop, width)

        def forward(self, waveform: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
            n = waveform.size(1) // self.hop
            frames = waveform[:, : n * self.hop].reshape(waveform.size(0), n, self.hop)
            return torch.tanh(self.proj(frames * 4.0))

    class TextStandIn(torch.nn.Module):  # ude2's text contract: forward(ids [B, 77]) -> [B, 77, width]
        def __init__(self, width):
            super().__init__()
            self.table = torch.nn.Embedding(97, width)

        def forward(self, ids: torch.Tensor) -> torch.Tensor:
            return self.table(ids % 97)

    text = torch.jit.script(TextStandIn(WIDTHS["d_text"]).eval())
    os.makedirs(os.path.join(out, "encoders"), exist_ok=True)
    text.save(os.path.join(out, "encoders", "text.pt"))
    modules = {}
    for kind, width in (("music", WIDTHS["d_audio"]), ("speech", WIDTHS["d_speech"])):
        m = StandIn(STAND_IN_HOPS[kind], width)
        with torch.no_grad():
            m.proj.weight.normal_(0.0, 1.0 / STAND_IN_HOPS[kind] ** 0.5, generator=gen)
        scripted = torch.jit.script(m.eval())
        path = os.path.join(out, "encoders", kind + ".pt")
        os.makedirs(os.path.dirname(path), exist_ok=True)
        scripted.save(path)
        modules[kind] = torch.jit.load(path)  # the official loop calls the very file ude2 loads
    return modules


class OfficialCall(torch.nn.Module):
    """The official code's call of a pretrained audio encoder: (audio, mask) -> (states, mask)."""

    def __init__(self, scripted):
        super().__init__()
        self.scripted = scripted

    def forward(self, audio, mask=None):
        states = self.scripted(audio, torch.full((audio.size(0),), audio.size(1), dtype=torch.long))
        return states, torch.ones(states.size(0), states.size(1), dtype=torch.bool)


def test_audio(gen, seconds):
    """A waveform with some structure: two drifting tones, their amplitude beating, and noise."""
    t = torch.arange(int(seconds * 16000)) / 16000.0
    wave = 0.3 * torch.sin(2 * np.pi * (180 + 40 * t) * t) * (0.6 + 0.4 * torch.sin(2 * np.pi * 1.7 * t))
    wave += 0.2 * torch.sin(2 * np.pi * 523 * t) + 0.05 * torch.randn(t.shape, generator=gen)
    return wave.float()


@torch.no_grad()
def record_greedy(model, host, encoders, out, gen, cases):
    """The official loops, greedy (topk 1), on the stand-in encoders: a2m and s2m, as demo.py calls them."""
    model.pretrained_models = torch.nn.ModuleDict({"audio_encoder": OfficialCall(encoders["music"]),
                                                   "speech_encoder": OfficialCall(encoders["speech"])})
    for task, seconds in (("a2m", 7.0), ("s2m", 6.5)):
        wave = test_audio(gen, seconds)
        wav_path = os.path.join(out, "cases", task + "_audio.wav")
        write_wav(wav_path, wave)
        audio = wave.unsqueeze(0)
        max_num_tokens = int(audio.size(-1) * 30 / 16000) // 4
        sos = torch.tensor(model.sos_id).view(1, 1).long()
        case = {"kind": "greedy", "domain": task, "audio": "cases/" + task + "_audio.wav", "parts": {}}
        for part in (["body"] if task == "a2m" else ["body", "left", "right"]):
            if task == "a2m":
                tokens = model.generate_audio_to_motion(audio=audio, tokens=sos, max_num_tokens=max_num_tokens,
                                                        topk=1, sas=False, temperature=1.0, block_size=160,
                                                        task="a2m", part=part)
            else:
                tokens = model.generate_speech_to_motion(audio=audio, emotion=torch.tensor([3]),
                                                         speaker_id=torch.tensor([11]), tokens=sos,
                                                         max_num_tokens=max_num_tokens, topk=1, sas=False,
                                                         temperature=1.0, block_size=160, task="s2m", part=part)
            codes = tokens[0] - 3  # ude2's motion ids
            case["parts"][part] = save(out, f"{task}_{part}_greedy", codes.numpy().astype(np.int64))
            # demo.py's "pred" of this part: decoded, then its torso at the origin
            if task == "s2m":
                motion = host.decode_tokens_long(tokens=tokens, seg_len=40, step_size=32 * 4, cat_name=task,
                                                 part_name=part)
            else:
                motion = host.decode_tokens(tokens=tokens, cat_name=task, part_name=part)
            motion = host.apply_inverse_translation(inp_motion=motion, init_trans=torch.zeros(1, 1, 3))
            case.setdefault("demo_pred", {})[part] = save(out, f"{task}_{part}_demo_pred",
                                                          motion.permute(0, 2, 1).numpy())
        case.update({"speaker": 11, "emotion": 3} if task == "s2m" else {})
        cases.append(case)
        cases.append(record_teacher_forced(model, task, audio, out, gen))


@torch.no_grad()
def record_teacher_forced(model, task, audio, out, gen):
    """The logits of given tokens after SOS over the first window (160 frames' audio), every position."""
    block = audio[:, : int(160 * 16000 / 30)]
    if task == "a2m":
        emb, mask = model.pretrained_models["audio_encoder"](block, mask=None)
        glob, seq, cond_mask = model.encoder.encode_audio(a_seq=emb, a_mask=mask)
    else:
        emb, _ = model.pretrained_models["speech_encoder"](block, mask=None)
        glob, seq, cond_mask = model.encoder.encode_speech(s_seq=emb, emo=torch.tensor([3]), ids=torch.tensor([11]),
                                                           s_mask=None)
    cond = torch.cat([model.style_proj(glob), seq], dim=1)
    sos = model.special_token_embedding(torch.tensor([model.sos_id])).view(1, 1, -1)
    case = {"kind": "teacher_forced", "domain": task, "audio": "cases/" + task + "_audio.wav", "tokens": {},
            "logits": {}}
    if task == "s2m":
        case.update({"speaker": 11, "emotion": 3})
    for part in (["body"] if task == "a2m" else ["body", "left", "right"]):
        n_codes = WIDTHS["codes_hand" if part != "body" else "codes_body"]
        codes = torch.randint(0, n_codes, (1, 39), generator=gen)
        embeds = torch.cat([sos, model.quantizers[task + "_" + part].get_codebook_entry(codes)], dim=1)
        logits = model.decoder(embeds, cond=cond, cond_mask=cond_mask, type=task, part=part)
        case["tokens"][part] = codes[0].tolist()
        case["logits"][part] = save(out, f"{task}_{part}_cli_logits", logits[0].numpy())
    return case


def write_wav(path, wave):
    import wave as wavefile
    pcm = (wave.clamp(-1, 1) * 32767).round().short().numpy().tobytes()
    with wavefile.open(path, "wb") as f:
        f.setnchannels(1)
        f.setsampwidth(2)
        f.setframerate(16000)
        f.writeframes(pcm)


@torch.no_grad()
def record_sas(model, out, gen):
    """The SaS distribution of one step (Quantizer.semantic_aware_sampling, as sample_one_token calls it at
    temperature 2), captured where the official code hands it to torch.multinomial."""
    logits = torch.randn(1, 1, WIDTHS["codes_body"] + 3, generator=gen) * 2.0
    logits[..., :3] = -10.0  # a motion code is the most likely token (a special one skips SaS there)
    idx_out = torch.topk(torch.softmax(logits, dim=-1), k=1, dim=-1)[1]
    captured = {}
    multinomial = torch.multinomial

    def spy(prob, num_samples, replacement=False):
        captured["prob"] = prob.clone()
        return multinomial(prob, num_samples, replacement=replacement)

    torch.multinomial = spy
    try:
        model.quantizers["t2m_body"].semantic_aware_sampling(idx_out.squeeze(dim=-1) - 3, logits=logits[..., 3:].clone(),
                                                             K=10, temperature=2.0)
    finally:
        torch.multinomial = multinomial
    prob = captured["prob"][0]
    return {"kind": "sas", "domain": "t2m", "part": "body", "temperature": 2.0,
            "logits": save(out, "t2m_body_sas_logits", logits[0, 0].numpy()),
            "weights": save(out, "t2m_body_sas_weights", (prob / prob.sum()).numpy())}


def clip_ids(caption, vocab_path):
    """CLIP's tokenize of a caption of lowercase ASCII words ([1, 77]: SOT, the BPE of each word, EOT, zeros).
    For such a caption CLIP's ftfy, whitespace clean-up and regex split are the identity and a split on spaces,
    so Python's standard library does it; other captions are refused."""
    import gzip
    if not re.fullmatch(r"[a-z]+( [a-z]+)*", caption):
        raise SystemExit(f"official_fixtures: caption {caption!r}: lowercase ASCII words only")
    byte_chars = list(range(ord("!"), ord("~") + 1)) + list(range(0xA1, 0xAC + 1)) + list(range(0xAE, 0xFF + 1))
    chars, n = list(byte_chars), 0
    for b in range(256):
        if b not in byte_chars:
            byte_chars.append(b)
            chars.append(256 + n)
            n += 1
    alphabet = [chr(c) for c in chars]
    merges = gzip.open(vocab_path).read().decode("utf-8").split("\n")[1:49152 - 256 - 2 + 1]
    merges = [tuple(m.split()) for m in merges]
    vocab = alphabet + [a + "</w>" for a in alphabet] + ["".join(m) for m in merges]
    vocab += ["<|startoftext|>", "<|endoftext|>"]
    index = {v: i for i, v in enumerate(vocab)}
    rank = {m: i for i, m in enumerate(merges)}
    ids = [index["<|startoftext|>"]]
    for word in caption.split(" "):
        parts = list(word[:-1]) + [word[-1] + "</w>"]
        while len(parts) > 1:
            pairs = [(rank.get((a, b), 1 << 30), i) for i, (a, b) in enumerate(zip(parts, parts[1:]))]
            best, i = min(pairs)
            if best == 1 << 30:
                break
            parts = parts[:i] + [parts[i] + parts[i + 1]] + parts[i + 2:]
        ids += [index[p] for p in parts]
    ids.append(index["<|endoftext|>"])
    return torch.tensor([ids + [0] * (77 - len(ids))], dtype=torch.long)


class OfficialTextCall(torch.nn.Module):
    """The official CLIP wrapper's call (networks/ude/clip_model.py, CLIP.forward, mask_padded): text -> (states
    zeroed past the end of text, pooled, mask [B, 1, 77]), over the stand-in text file ude2 loads."""

    def __init__(self, scripted, vocab_path):
        super().__init__()
        self.scripted = scripted
        self.vocab_path = vocab_path

    def forward(self, text, mask=None, return_pooler=True):
        ids = torch.cat([clip_ids(t, self.vocab_path) for t in text])
        eot = (ids == 49407).long().argmax(1, keepdim=True)
        valid = torch.arange(77).unsqueeze(0) <= eot
        states = self.scripted(ids) * valid.unsqueeze(-1).float()
        return states, states[:, 0], valid.unsqueeze(1)


@torch.no_grad()
def record_text_greedy(model, host, out, vocab_path):
    """The official text loop, greedy, as demo.py calls it (54 tokens at most), on the stand-in text file; and
    demo.py's pred of its tokens."""
    text = torch.jit.load(os.path.join(out, "encoders", "text.pt"))
    model.pretrained_models = torch.nn.ModuleDict({"text_encoder": OfficialTextCall(text, vocab_path)})
    caption = "the person kicks with the left leg"  # 11 tokens before EOS with these random weights
    tokens = model.generate_text_to_motion([caption], max_num_tokens=54, topk=1, sas=False, temperature=1.0,
                                           task="t2m", part="body")
    motion = host.decode_tokens(tokens=tokens, cat_name="t2m", part_name="body")
    motion = host.apply_inverse_translation(inp_motion=motion, init_trans=torch.zeros(1, 1, 3))
    return {"kind": "greedy_text", "domain": "t2m", "caption": caption,
            "ids": clip_ids(caption, vocab_path)[0].tolist(),
            "parts": {"body": save(out, "t2m_body_greedy", (tokens[0] - 3).numpy().astype(np.int64))},
            "demo_pred": {"body": save(out, "t2m_body_demo_pred", motion.permute(0, 2, 1).numpy())}}


PRIOR = {"arch_path": ".perception.motion_vae.model", "arch_name": "MotionEncoderV1", "d_input": 75,
         "d_model": 32, "d_inner": 48, "n_head": 4, "n_layer": 2, "dropout": 0.1, "activation": "gelu"}


@torch.no_grad()
def record_prior(out, seed):
    """The motion VAE prior (networks/perception/motion_vae/model.py) at small widths, saved as the released
    perception/motionvae_best.pth ({"encoder", "decoder", "epoch"}, as modules/ude/trainer.py reads "encoder"), and
    its mu and log sigma^2 on two padded sequences of random body vectors. Its own RNG, so the other fixtures stay
    as they were."""
    import networks.perception.motion_vae.model as vae_model
    with torch.random.fork_rng():
        torch.manual_seed(seed + 101)
        encoder = vae_model.MotionEncoderV1(**PRIOR).eval()
        decoder = vae_model.MotionDecoderV1(**PRIOR).eval()
        gen = torch.Generator().manual_seed(seed + 102)
        x = torch.randn(2, 37, 75, generator=gen)
    lengths = [37, 25]
    mask = torch.zeros(2, 37, dtype=torch.bool)
    for i, n in enumerate(lengths):
        mask[i, :n] = True
        x[i, n:] = 0.0
    path = os.path.join(out, "pretrained_models", "perception", "motionvae_best.pth")
    os.makedirs(os.path.dirname(path), exist_ok=True)
    state = {"encoder": encoder.state_dict(), "decoder": decoder.state_dict(), "epoch": 3}
    torch.save(state, path)
    renamed = dict(state)
    renamed["encoder"] = {(k.replace("linear1", "linear_1") if k.startswith("encoder.layers.1.linear1.") else k): v
                          for k, v in state["encoder"].items()}
    torch.save(renamed, os.path.join(out, "bad", "prior_renamed.pth"))
    dist = encoder(x, mask)
    return {"kind": "prior", "features": save(out, "prior_features", x.numpy()),
            "mask": save(out, "prior_mask", mask.numpy().astype(np.uint8)),
            "mu": save(out, "prior_mu", dist.loc[:, 0].numpy()),
            "logvar": save(out, "prior_logvar", (2.0 * dist.scale.log())[:, 0].numpy())}


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--official", required=True, help="a checkout of zixiangzhou916/UDE-2")
    ap.add_argument("--out", required=True, help="the fixture folder (tests/data/official)")
    ap.add_argument("--seed", type=int, default=1)
    ap.add_argument("--clip-vocab", default=os.path.join(os.path.dirname(os.path.abspath(__file__)), "..", "..",
                                                         "shared", "data", "clip", "bpe_simple_vocab_16e6.txt.gz"),
                    help="CLIP's BPE merges (../shared/data/clip by default)")
    args = ap.parse_args()
    out = os.path.abspath(args.out)
    official = os.path.abspath(args.official)
    torch.manual_seed(args.seed)
    gen = torch.Generator().manual_seed(args.seed)
    demo, seqvq = import_official(args.official)
    import yaml

    os.makedirs(out, exist_ok=True)
    cases = []
    vqvae, host = write_tokenizers(demo, seqvq, out, gen, cases)
    model, ude = build_generator(host, out, gen)
    record_generator(model, out, gen, cases)
    encoders = write_stand_in_encoders(out, gen)
    record_greedy(model, host, encoders, out, gen, cases)
    cases.append(record_sas(model, out, gen))
    cases.append(record_prior(out, args.seed))
    cases.append(record_text_greedy(model, host, out, os.path.abspath(args.clip_vocab)))
    checkpoints = {d: {p: "pretrained_models/" + rel for dd, p, _, rel in TOKENIZERS if dd == d}
                   for d in ("t2m", "a2m", "s2m")}
    config = {"model": {"vqvae": vqvae, "ude": ude, "perception": {"all": PRIOR}},
              "train": {"checkpoints": {"perception": {"all": "pretrained_models/perception/motionvae_best.pth"}}},
              "eval": {"checkpoints": {"vqvae": checkpoints, "ude": "pretrained_models/ude2/ude2_best.pth"}}}
    with open(os.path.join(out, "config.yaml"), "w") as f:
        f.write("# config_exp1.yaml's shape at the widths of scripts/official_fixtures.py (seed %d)\n" % args.seed)
        yaml.safe_dump(config, f, sort_keys=False)
    with open(os.path.join(out, "cases.json"), "w") as f:
        json.dump({"seed": args.seed, "torch": torch.__version__, "cases": cases}, f, indent=1)
        f.write("\n")
    tensors = write_manifest(seqvq, official, out)
    print(f"official_fixtures: {len(cases)} cases in {out}; a manifest of {tensors} full-size tensors in {out}/full")


if __name__ == "__main__":
    main()
