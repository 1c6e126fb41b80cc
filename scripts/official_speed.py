#!/usr/bin/python3
"""The official loop and ude2 side by side, on the same weights: speech to motion, greedy, so the tokens are equal.

  /usr/bin/python3 scripts/official_speed.py --official CHECKOUT --bin build/bin [--seconds 10] [--threads 1,2]
      [--work DIR] [--repeats 1]

Builds the official modules at configs/ude/config_exp1.yaml's sizes with random weights (their own
initialisation, seeded) and saves them in the released layout under --work. It imports that folder with
`ude2-data import-official`, using a stand-in speech encoder of HuBERT-large's contract (a TorchScript file, 1024
wide, 50 states per second, frames through a Linear). Both sides call the same file as their speech encoder, so
the times compare the model, not HuBERT. Then, at each thread count, it times demo.py's speech loop (the official
code under Debian's torch, as demo.py calls it: generate_speech_to_motion for body, left and right, then
decode_tokens_long) and `ude2-generate --schedule official --sampling greedy` on the same audio. It checks that
the tokens are equal and prints a markdown table. The timings leave out model loading on both sides.
"""
import argparse
import json
import os
import re
import subprocess
import sys
import time
import types

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
from official_fixtures import OfficialCall, write_wav  # noqa: E402  (the same official call of an encoder)


def load_official(checkout):
    sys.path.insert(0, os.path.abspath(checkout))
    if "tqdm" not in sys.modules:
        stub = types.ModuleType("tqdm")
        stub.tqdm = lambda x, **kwargs: x
        sys.modules["tqdm"] = stub
    # ude2's programs then run from the checkout: they find the CLIP vocabulary beside this project, not there.
    vocab = os.path.join(os.path.dirname(os.path.dirname(os.path.abspath(__file__))), "..", "shared", "data", "clip",
                         "bpe_simple_vocab_16e6.txt.gz")
    if os.path.exists(vocab):
        os.environ.setdefault("UDE2_CLIP_VOCAB", os.path.abspath(vocab))
    os.chdir(checkout)
    import yaml
    import demo
    import networks.ude.seqvq as seqvq
    import networks.ude.ude_model as ude_model
    with open(os.path.join("configs", "ude", "config_exp1.yaml")) as f:
        opt = yaml.safe_load(f)
    return demo, seqvq, ude_model, opt


class StandInHubert(torch.nn.Module):
    def __init__(self):
        super().__init__()
        self.proj = torch.nn.Linear(320, 1024)

    def forward(self, waveform: torch.Tensor, lengths: torch.Tensor) -> torch.Tensor:
        n = waveform.size(1) // 320
        return torch.tanh(self.proj(waveform[:, : n * 320].reshape(waveform.size(0), n, 320) * 4.0))


def build_released(demo, seqvq, ude_model, opt, work):
    """The official modules with random weights, saved as pretrained_models/; returns the demo host."""
    torch.manual_seed(7)
    host = demo.DEMO.__new__(demo.DEMO)
    host.device = torch.device("cpu")
    host.models = {}
    released = os.path.join(work, "pretrained_models")
    for task, parts in opt["model"]["vqvae"].items():
        for part, confs in parts.items():
            state = {}
            for key, conf in confs.items():
                m = getattr(seqvq, conf["arch_name"])(**conf).eval()
                host.models[f"{task}_{part}_{key}"] = m
                state[f"{part}_{key}"] = m.state_dict()
            path = os.path.join(released, opt["eval"]["checkpoints"]["vqvae"][task][part].replace("pretrained_models/", "", 1))
            os.makedirs(os.path.dirname(path), exist_ok=True)
            torch.save(state, path)
    conf = dict(opt["model"]["ude"])
    conf.pop("pretrained", None)
    model = ude_model.UDEModel(conf)
    for name, m in host.models.items():
        if name.endswith("_quantizer"):
            model.setup_quantizer(quantizer=m, name="_".join(name.split("_")[:2]))
    with torch.no_grad():  # rows past a hand codebook's codes: never chosen (the official loop would index past it)
        for part in ("left", "right"):
            model.decoder.heads["s2m_" + part].head.weight[512 + 3:] = 0.0
    model.eval()
    path = os.path.join(released, opt["eval"]["checkpoints"]["ude"].replace("pretrained_models/", "", 1))
    os.makedirs(os.path.dirname(path), exist_ok=True)
    torch.save({"model": model.state_dict()}, path)
    host.models["ude"] = model
    return host, released


@torch.no_grad()
def official_speech(host, audio):
    """demo.py's generate_motion_from_speech for one file, greedy: tokens and motion of every part."""
    model = host.models["ude"]
    max_num_tokens = int(audio.size(-1) * 30 / 16000) // 4
    tokens = {}
    for part in ("body", "left", "right"):
        sos = torch.tensor(model.sos_id).view(1, 1).long()
        pred = model.generate_speech_to_motion(audio=audio, emotion=torch.tensor([0]), speaker_id=torch.tensor([11]),
                                               tokens=sos, max_num_tokens=max_num_tokens, topk=1, sas=False,
                                               temperature=1.0, block_size=160, task="s2m", part=part)
        motion = host.decode_tokens_long(tokens=pred, seg_len=40, step_size=32 * 4, cat_name="s2m", part_name=part)
        host.apply_inverse_translation(inp_motion=motion, init_trans=torch.zeros(1, 1, 3))
        tokens[part] = (pred[0] - 3).tolist()
    return tokens


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--official", required=True)
    ap.add_argument("--bin", required=True, help="ude2's build/bin")
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--threads", default="1,2")
    ap.add_argument("--work", default="/tmp/ude2-official-speed")
    ap.add_argument("--repeats", type=int, default=1)
    args = ap.parse_args()
    bin_dir = os.path.abspath(args.bin)
    work = os.path.abspath(args.work)
    os.makedirs(work, exist_ok=True)
    demo, seqvq, ude_model, opt = load_official(args.official)
    host, released = build_released(demo, seqvq, ude_model, opt, work)
    hubert = torch.jit.script(StandInHubert().eval())
    hubert.save(os.path.join(work, "hubert_standin.pt"))
    host.models["ude"].pretrained_models = torch.nn.ModuleDict(
        {"speech_encoder": OfficialCall(torch.jit.load(os.path.join(work, "hubert_standin.pt")))})
    gen = torch.Generator().manual_seed(3)
    t = torch.arange(int(args.seconds * 16000)) / 16000.0
    wave = (0.3 * torch.sin(2 * np.pi * (180 + 40 * t) * t) + 0.05 * torch.randn(t.shape, generator=gen)).float()
    wav = os.path.join(work, "speech.wav")
    write_wav(wav, wave)
    audio = torch.from_numpy(np.frombuffer(open(wav, "rb").read()[44:], dtype=np.int16).astype(np.float32) / 32768.0)
    audio = audio.unsqueeze(0)
    # The config ude2 imports: config_exp1's model and checkpoints (the file itself, from the checkout).
    out = os.path.join(work, "imported")
    subprocess.run(["rm", "-rf", out], check=True)
    for kind in ("text", "music"):  # encoders for the other domains' heads (not timed)
        subprocess.run([sys.executable, os.path.join(os.path.dirname(bin_dir), "..", "scripts", "export_encoders.py"),
                        "random", "--kind", kind, "--output-dim", "512" if kind == "text" else "256",
                        "--out", os.path.join(work, kind + ".pt")], check=True, capture_output=True)
    subprocess.run([os.path.join(bin_dir, "ude2-data"), "import-official", "--from", released, "--config",
                    os.path.join("configs", "ude", "config_exp1.yaml"), "--out", out,
                    "--text-encoder", os.path.join(work, "text.pt"), "--music-encoder", os.path.join(work, "music.pt"),
                    "--speech-encoder", os.path.join(work, "hubert_standin.pt")], check=True, capture_output=True)
    rows = []
    for threads in [int(x) for x in args.threads.split(",")]:
        torch.set_num_threads(threads)
        official_times, ude2_times = [], []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            official = official_speech(host, audio)
            official_times.append(time.perf_counter() - t0)
            tokens_json = os.path.join(work, f"tokens_{threads}.json")
            r = subprocess.run([os.path.join(bin_dir, "ude2-generate"), "--checkpoint", out, "--speech", wav,
                                "--speaker", "11", "--emotion", "0", "--sampling", "greedy", "--schedule", "official",
                                "--threads", str(threads), "--tokens-out", tokens_json,
                                "--out", os.path.join(work, "out.bvh")], check=True, capture_output=True, text=True)
            took = float(re.search(r"in ([0-9.]+) s \(", r.stdout).group(1))
            ude2_times.append(took)
            ours = json.load(open(tokens_json))["samples"][0]
            equal = all(ours[ude2_part] == official[part]
                        for part, ude2_part in (("body", "torso"), ("left", "left_hand"), ("right", "right_hand")))
        o, u = float(np.median(official_times)), float(np.median(ude2_times))
        rows.append((threads, o, u, equal, len(official["body"])))
    print(f"speech {args.seconds:g} s, config_exp1 sizes, random weights, greedy, the official schedule "
          f"(torch {torch.__version__}, {args.repeats} run(s) each, median)")
    print("| threads | official loop (demo.py) | ude2-generate --schedule official | official / ude2 | tokens per part | equal |")
    print("|---|---|---|---|---|---|")
    for threads, o, u, equal, n in rows:
        print(f"| {threads} | {o:.1f} s | {u:.1f} s | {o / u:.1f}x | {n} | {'yes' if equal else 'NO'} |")


if __name__ == "__main__":
    main()
