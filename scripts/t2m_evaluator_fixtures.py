#!/usr/bin/python3
"""The field's HumanML3D evaluator (Guo et al. 2022) run by its own code, as test data for ude2's T2mMatching.

  /usr/bin/python3 scripts/t2m_evaluator_fixtures.py --t2m CHECKOUT --out tests/data/t2m_evaluator [--seed 1]

CHECKOUT is a clone of EricGuo5513/text-to-motion; its networks/modules.py (MovementConvEncoder,
TextEncoderBiGRUCo, MotionEncoderBiGRUCo, their initialisation) and utils/word_vectorizer.py (WordVectorizer) are
imported from there, and nothing of them enters the project. The modules are built at small widths with random
weights (the released ones are 19M parameters, 76 MB: too large for the repository) and saved in the released
layout (OUT/finest.tar: the three state dicts, the epoch and an optimizer state), with a small GloVe subset in the
released files (OUT/glove/our_vab_{data.npy, words.pkl, idx.pkl}) and the evaluator's statistics
(OUT/mean.npy, OUT/std.npy). The embeddings of three motions (HumanML3D vectors of 64, 40 and 16 frames) and of
three captions (a short one, one with words outside the vocabulary and VIP words, one past 20 tokens) are
recorded as the evaluator wrapper computes them (networks/evaluator_wrapper.py: motions normalised, sorted by
length, lengths // 4; captions as the evaluation dataset builds them: sos, the tokens cut to 20, eos, unk
padding to 22). Writes OUT/cases.json.
"""
import argparse
import json
import os
import pickle
import sys

import numpy as np
import torch

WIDTHS = {"word": 8, "movement_hidden": 32, "movement_latent": 24, "text_hidden": 16, "motion_hidden": 20,
          "embedding": 12}
WORDS = ["unk", "sos", "eos", "a", "person", "walks", "forward", "and", "turns", "left", "kicks", "with", "the",
         "right", "leg", "slowly", "then", "jumps"]
CAPTIONS = [
    "a/DET person/NOUN walks/VERB forward/ADV",
    "the/DET person/NOUN cartwheels/VERB slowly/ADV and/CCONJ kicks/VERB with/ADP the/DET left/ADJ leg/NOUN",
    " ".join(["a/DET person/NOUN walks/VERB forward/ADV and/CCONJ turns/VERB left/ADV then/ADV jumps/VERB"] * 3),
]


def sentence(tokens, max_text_len=20):
    """The evaluation dataset's token list (data/dataset.py, Text2MotionDatasetV2.__getitem__)."""
    if len(tokens) < max_text_len:
        tokens = ["sos/OTHER"] + tokens + ["eos/OTHER"]
        length = len(tokens)
        tokens = tokens + ["unk/OTHER"] * (max_text_len + 2 - length)
    else:
        tokens = ["sos/OTHER"] + tokens[:max_text_len] + ["eos/OTHER"]
        length = len(tokens)
    return tokens, length


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--t2m", required=True, help="a checkout of EricGuo5513/text-to-motion")
    ap.add_argument("--out", required=True)
    ap.add_argument("--seed", type=int, default=1)
    args = ap.parse_args()
    sys.path.insert(0, os.path.abspath(args.t2m))
    from networks.modules import MovementConvEncoder, MotionEncoderBiGRUCo, TextEncoderBiGRUCo
    from utils.word_vectorizer import POS_enumerator, WordVectorizer

    torch.manual_seed(args.seed)
    gen = torch.Generator().manual_seed(args.seed)
    w = WIDTHS
    movement = MovementConvEncoder(263 - 4, w["movement_hidden"], w["movement_latent"]).eval()
    text = TextEncoderBiGRUCo(w["word"], len(POS_enumerator), w["text_hidden"], w["embedding"], "cpu").eval()
    motion = MotionEncoderBiGRUCo(w["movement_latent"], w["motion_hidden"], w["embedding"], "cpu").eval()
    out = os.path.abspath(args.out)
    os.makedirs(os.path.join(out, "glove"), exist_ok=True)
    os.makedirs(os.path.join(out, "cases"), exist_ok=True)
    opt = torch.optim.Adam(motion.parameters(), lr=1e-4)
    torch.save({"movement_encoder": movement.state_dict(), "text_encoder": text.state_dict(),
                "motion_encoder": motion.state_dict(), "opt_motion_encoder": opt.state_dict(), "epoch": 11},
               os.path.join(out, "finest.tar"))
    vectors = torch.randn(len(WORDS), w["word"], generator=gen).numpy().astype(np.float32)
    np.save(os.path.join(out, "glove", "our_vab_data.npy"), vectors)
    with open(os.path.join(out, "glove", "our_vab_words.pkl"), "wb") as f:
        pickle.dump(WORDS, f)
    with open(os.path.join(out, "glove", "our_vab_idx.pkl"), "wb") as f:
        pickle.dump({word: i for i, word in enumerate(WORDS)}, f)
    mean = torch.randn(263, generator=gen) * 0.1
    std = torch.rand(263, generator=gen) + 0.5
    np.save(os.path.join(out, "mean.npy"), mean.numpy().astype(np.float32))
    np.save(os.path.join(out, "std.npy"), std.numpy().astype(np.float32))

    with torch.no_grad():
        lengths = torch.tensor([64, 40, 16])
        raw = torch.randn(3, 64, 263, generator=gen)
        for i, n in enumerate(lengths.tolist()):
            raw[i, n:] = 0.0
        motions = (raw - mean) / std  # as the evaluation dataset normalises them
        for i, n in enumerate(lengths.tolist()):
            motions[i, n:] = 0.0
        order = np.argsort(lengths.tolist())[::-1].copy()  # the wrapper sorts by length
        movements = movement(motions[order][..., :-4])
        embedded = motion(movements, lengths[order] // 4)
        motion_embeddings = torch.empty_like(embedded)
        motion_embeddings[torch.from_numpy(order)] = embedded

        vectorizer = WordVectorizer(os.path.join(out, "glove"), "our_vab")
        words, pos, lens = [], [], []
        for caption in CAPTIONS:
            tokens, length = sentence(caption.split(" "))
            pairs = [vectorizer[t] for t in tokens]
            words.append(np.stack([p[0] for p in pairs]))
            pos.append(np.stack([p[1] for p in pairs]))
            lens.append(length)
        word_t = torch.from_numpy(np.stack(words)).float()
        pos_t = torch.from_numpy(np.stack(pos)).float()
        order = np.argsort(lens)[::-1].copy()  # pack_padded_sequence wants them sorted
        embedded = text(word_t[order], pos_t[order], torch.tensor(lens)[order])
        text_embeddings = torch.empty_like(embedded)
        text_embeddings[torch.from_numpy(order)] = embedded

    def save(name, array):
        np.save(os.path.join(out, "cases", name + ".npy"), np.ascontiguousarray(array))
        return "cases/" + name + ".npy"

    cases = {"seed": args.seed, "torch": torch.__version__, "widths": WIDTHS,
             "motion": {"vectors": save("motion_vectors", raw.numpy()), "lengths": lengths.tolist(),
                        "embeddings": save("motion_embeddings", motion_embeddings.numpy())},
             "text": {"captions": CAPTIONS, "lengths": lens, "word_vectors": save("text_words", word_t.numpy()),
                      "pos_one_hots": save("text_pos", pos_t.numpy()),
                      "embeddings": save("text_embeddings", text_embeddings.numpy())}}
    with open(os.path.join(out, "cases.json"), "w") as f:
        json.dump(cases, f, indent=1)
        f.write("\n")
    print(f"t2m_evaluator_fixtures: 3 motions and 3 captions in {out}")


if __name__ == "__main__":
    main()
