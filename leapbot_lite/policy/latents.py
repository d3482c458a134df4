"""The latent dataset: demonstration windows encoded once by the frozen JEPA and the ISAE.

Stage III trains the MoT in ISAE latent space with both encoders frozen (appendix "Stage III:
Asymmetric World-Action Co-Diffusion"), so images are encoded once, here.

Format (``FORMAT_VERSION`` = 1), a directory written atomically (``latents.json`` last):

``latents.safetensors``
    ``frames        (F, v, t, h, w, d_z) f32``  ISAE mean ``mu`` of every demo step, both views
    (the observation clip ending at the step, ``LatentsConfig.obs_clip``)
    ``frame_episode (F,) i64``, ``frame_step (F,) i64``
    ``obs_frame (M,) i64``   row of ``frames`` holding window i's current observation
    ``fut_frame (M,) i64``   row holding its future observation (k steps ahead, clamped)
    ``actions (M, H, 7) f32`` raw (un-normalised) actions; ``action_mask (M, H) u8`` (0 = pad)
    ``proprio (M, 7) f32``, ``episode (M,) i64``, ``step (M,) i64``, ``instruction_id (M,) i64``
    ``text (U, n_text, text_dim) f32``, ``text_mask (U, n_text) u8``: instruction embeddings
    from the mot text encoder, one row per distinct instruction string
``latents.json``
    ``format_version``, ``config`` (:class:`LatentsConfig`), ``sources`` (fingerprints of the
    encoder, ISAE and demos directories: dir name, config hash, weight-file hashes),
    ``text_encoder`` (its config), ``instructions`` (strings, by id), ``grid``, shapes, counts.

:class:`LatentDataset` refuses a directory whose format version or recorded sources changed
with a :class:`~leapbot_lite.config.ConfigError`.
"""

from __future__ import annotations

import dataclasses
import json
import logging
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import Dataset

from leapbot_lite.config import ConfigError, check, config_hash
from leapbot_lite.io import atomic_path, atomic_write_json, file_sha256
from leapbot_lite.mot import MoTConfig
from leapbot_lite.policy.encode import OBS_CLIPS, embed_instructions, encode_frames
from leapbot_lite.policy.objects import object_positions
from leapbot_lite.policy.raw_visual import pixel_table
from leapbot_lite.progress import progress

log = logging.getLogger(__name__)

FORMAT_VERSION = 1
TENSORS = "latents.safetensors"
META = "latents.json"


def artifact_fingerprint(path: str | Path) -> dict:
    """An upstream artifact's dir name, config hash (``done.json`` or ``config.json``),
    ``manifest.json`` hash (demos) and weight-file hashes."""
    path = Path(path)
    check(path.is_dir(), "source artifact", "an existing directory", str(path))
    fp: dict = {"dir": path.name}
    for name in ("done.json", "config.json"):
        if (path / name).exists():
            rec = json.loads((path / name).read_text())
            fp["config_hash"] = config_hash(rec.get("config", rec) if name == "done.json" else rec)
            break
    if (path / "manifest.json").exists():
        fp["manifest"] = file_sha256(path / "manifest.json")[:16]
    fp["weights"] = {p.name: file_sha256(p)[:16] for p in sorted(path.glob("*.safetensors"))}
    return fp


def check_sources(meta: dict, where: str) -> None:
    """Raise ``ConfigError`` if a recorded source directory changed since the cache was built."""
    for role, rec in meta.get("sources", {}).items():
        src = Path(rec["path"])
        if not src.exists():
            log.warning("latent cache %s: source %s (%s) is gone; cannot re-verify", where, role, src)
            continue
        now = artifact_fingerprint(src)
        if now != rec["fingerprint"]:
            raise ConfigError(
                f"stale latent cache {where}: source '{role}' ({src}) changed since it was built "
                f"(expected fingerprint {rec['fingerprint']}, got {now}); rebuild the 'latents' stage")


TEXT_ENCODERS = ("hashed", "minilm")


@dataclasses.dataclass
class LatentsConfig:
    """Which windows to encode. ``horizon`` must equal the MoT's action chunk length H."""

    horizon: int = 8
    future_k: int = 8  # k: the anchor's target is the observation k steps ahead (end of chunk)
    views: tuple[str, ...] = ("third", "wrist")
    encode_batch: int = 64
    obs_clip: str = "history"  # the observation's JEPA clip, policy.encode.OBS_CLIPS
    # "hashed" (the offline stand-in for the paper's frozen T5) | "minilm" (mot.text)
    text_encoder: str = "hashed"
    # the hashed encoder's width and length (the MoT's text_dim / text_len)
    text_dim: int = 32
    text_len: int = 8

    def __post_init__(self):
        for name in ("horizon", "future_k", "text_dim", "text_len"):
            v = getattr(self, name)
            check(isinstance(v, int) and v >= 1, name, "int >= 1", v)
        self.views = tuple(self.views)
        check(len(self.views) >= 1 and all(v in ("third", "wrist") for v in self.views), "views",
              "a non-empty subset of ('third', 'wrist')", self.views)
        check(self.encode_batch >= 1, "encode_batch", ">= 1", self.encode_batch)
        check(self.obs_clip in OBS_CLIPS, "obs_clip", f"one of {OBS_CLIPS}", self.obs_clip)
        check(self.text_encoder in TEXT_ENCODERS, "text_encoder", f"one of {TEXT_ENCODERS}",
              self.text_encoder)

    @classmethod
    def preset(cls, scale: str) -> "LatentsConfig":
        m = MoTConfig.preset(scale)
        return cls(horizon=m.horizon, future_k=m.horizon, text_dim=m.text_dim, text_len=m.text_len,
                   encode_batch={"toy": 64, "small": 64, "paper": 256}[scale])


def build_latent_dataset(demos_dir, encoder_dir, isae_dir, out_dir, cfg: LatentsConfig,
                         text_encoder, show_progress: bool = True, fx=None, isae=None,
                         text_record: dict | None = None) -> dict:
    """Encode every window of ``demos_dir`` into ``out_dir`` (module docstring) -> a summary.

    ``text_record`` (``stages.make_text_encoder``) is stored in ``latents.json``; ``fx`` /
    ``isae``: already-loaded encoders. Per-episode latents go to ``out_dir/parts/`` first, so an
    interrupted build resumes."""
    from safetensors.torch import load_file, save_file

    from leapbot_lite.data import EpisodeDir, WindowDataset

    out_dir = Path(out_dir)
    parts = out_dir / "parts"
    parts.mkdir(parents=True, exist_ok=True)
    sources = {role: {"path": str(Path(p).resolve()), "fingerprint": artifact_fingerprint(p)}
               for role, p in (("encoder", encoder_dir), ("isae", isae_dir), ("demos", demos_dir))}
    stamp = {"format_version": FORMAT_VERSION, "sources": sources, "config": dataclasses.asdict(cfg)}
    stamp_path = parts / "stamp.json"
    if stamp_path.exists() and json.loads(stamp_path.read_text()) != json.loads(json.dumps(stamp)):
        log.info("latents: sources changed since the partial build; starting over")
        for p in parts.glob("episode_*.safetensors"):
            p.unlink()
    atomic_write_json(stamp_path, stamp)

    if fx is None:
        from leapbot_lite.jepa import load_feature_extractor

        fx = load_feature_extractor(encoder_dir)
    if isae is None:
        from leapbot_lite.isae import load_isae

        isae = load_isae(isae_dir)
    if hasattr(isae, "eval"):
        isae.eval()
    demos = EpisodeDir(demos_dir)
    # views=(): the windows' actions, masks and proprio without decoding any image
    windows = WindowDataset(demos_dir, horizon=cfg.horizon, future_k=cfg.future_k, views=())
    episodes = list(windows.episodes)  # directory indices (successful episodes by default)

    # 1) every step of every episode through JEPA -> ISAE (mu), resumable per episode
    for e in progress(episodes, desc="latents: encode", enable=show_progress):
        part = parts / f"episode_{e:06d}.safetensors"
        if part.exists():
            continue
        ep = demos.episode(e, keys=tuple(cfg.views))
        z = torch.stack([encode_frames(fx, isae, ep[v], cfg.encode_batch, cfg.obs_clip)
                         for v in cfg.views], 1)
        with atomic_path(part) as tmp:
            save_file({"z": z.contiguous()}, str(tmp))
    frames, frame_ep, frame_step, offset, length = [], [], [], {}, {}
    for e in episodes:
        z = load_file(str(parts / f"episode_{e:06d}.safetensors"))["z"]  # (T, v, t, h, w, d_z)
        offset[e], length[e] = sum(len(f) for f in frames), len(z)
        frames.append(z)
        frame_ep.append(torch.full((len(z),), e, dtype=torch.int64))
        frame_step.append(torch.arange(len(z), dtype=torch.int64))
    frames_t = torch.cat(frames)
    grid = tuple(frames_t.shape[2:5])

    # 2) windows: actions, mask, proprio, instruction, and the rows of their two frames.
    cols = {k: [] for k in ("obs_frame", "fut_frame", "actions", "action_mask", "proprio",
                            "episode", "step", "instruction_id")}
    instructions: list[str] = []
    for i in progress(range(len(windows)), desc="latents: windows", enable=show_progress):
        w = windows[i]
        e, s = int(w["episode"]), int(w["step"])
        T = length[e]
        check(0 <= s < T, f"window {i} step", f"in [0, {T})", s)
        if w["instruction"] not in instructions:
            instructions.append(w["instruction"])
        cols["obs_frame"].append(offset[e] + s)
        cols["fut_frame"].append(offset[e] + min(s + cfg.future_k, T - 1))
        cols["actions"].append(torch.as_tensor(np.asarray(w["actions"]), dtype=torch.float32))
        cols["action_mask"].append(torch.as_tensor(np.asarray(w["action_mask"]), dtype=torch.uint8))
        cols["proprio"].append(torch.as_tensor(np.asarray(w["proprio"]), dtype=torch.float32))
        cols["episode"].append(e)
        cols["step"].append(s)
        cols["instruction_id"].append(instructions.index(w["instruction"]))
    tensors = {k: (torch.stack(v) if isinstance(v[0], torch.Tensor) else torch.tensor(v))
               for k, v in cols.items()}
    text, text_mask = embed_instructions(text_encoder, instructions)
    tensors.update(frames=frames_t.float().contiguous(), frame_episode=torch.cat(frame_ep),
                   frame_step=torch.cat(frame_step), text=text.float().contiguous(),
                   text_mask=text_mask.to(torch.uint8).contiguous())
    with atomic_path(out_dir / TENSORS) as tmp:
        save_file({k: v.contiguous() for k, v in tensors.items()}, str(tmp))
    meta = {
        "format_version": FORMAT_VERSION, "config": dataclasses.asdict(cfg), "sources": sources,
        "text_encoder": dict(text_record or {"class": type(text_encoder).__name__}), "instructions": instructions,
        "grid": list(grid), "d_z": int(frames_t.shape[-1]), "n_windows": len(tensors["episode"]),
        "n_frames": len(frames_t), "n_episodes": len(episodes), "episodes": episodes,
        "shapes": {k: list(v.shape) for k, v in tensors.items()},
    }
    atomic_write_json(out_dir / META, meta)
    for p in sorted(parts.glob("*")):
        p.unlink()
    parts.rmdir()
    return {**{k: meta[k] for k in ("n_windows", "n_frames", "n_episodes", "grid", "d_z")},
            "bytes": (out_dir / TENSORS).stat().st_size}


def read_meta(path: str | Path) -> dict:
    """``latents.json`` of a latent dataset, with the format version checked."""
    path = Path(path)
    check((path / META).exists(), "latent dataset", f"a directory with {META}", str(path))
    meta = json.loads((path / META).read_text())
    if meta.get("format_version") != FORMAT_VERSION:
        raise ConfigError(f"stale latent cache {path}: format_version expected {FORMAT_VERSION}, "
                          f"got {meta.get('format_version')!r}; rebuild the 'latents' stage")
    return meta


OBJECT_KEYS = ("obj_xy", "alt_id", "alt_obj_xy")  # per-window tensors of attach_objects


class LatentDataset(Dataset):
    """Windows of a latent dataset (held in memory), optionally of some ``episodes`` only.

    Item: ``z_obs, z_fut (v, t, h, w, d_z)``, ``actions (H, 7)`` raw, ``action_mask (H,)``
    bool, ``proprio (7,)``, ``text (n_text, text_dim)``, ``text_mask (n_text,)`` bool,
    ``episode``, ``step``; ``obj_xy (4,)`` and ``alt_*`` after :meth:`attach_objects`,
    ``pixels (v, s, s, 3)`` uint8 after :meth:`attach_pixels`.
    """

    def __init__(self, path: str | Path, episodes=None, verify_sources: bool = True,
                 _tensors: dict | None = None):
        from safetensors.torch import load_file

        self.path = Path(path)
        self.meta = read_meta(self.path)
        if verify_sources and _tensors is None:
            check_sources(self.meta, str(self.path))
        if _tensors is None:
            from leapbot_lite.engine.checkpoint import verify_recorded_digest

            verify_recorded_digest(self.path / TENSORS)  # the sha256 done.json records
        t = _tensors if _tensors is not None else load_file(str(self.path / TENSORS))
        self._t = t
        self.frames, self.text = t["frames"], t["text"]
        self.text_mask = t["text_mask"].bool()
        rows = torch.arange(len(t["episode"]))
        if episodes is not None:
            wanted = torch.as_tensor(sorted(set(int(e) for e in episodes)), dtype=torch.int64)
            known = set(t["episode"].tolist())
            missing = [int(e) for e in wanted if int(e) not in known]
            check(not missing, "episodes", f"episode ids in the latent dataset {sorted(known)[:5]}..",
                  missing)
            rows = rows[torch.isin(t["episode"], wanted)]
        self.rows = rows
        keys = ("obs_frame", "fut_frame", "actions", "proprio", "episode", "step",
                "instruction_id") + tuple(k for k in OBJECT_KEYS if k in t)
        self.w = {k: t[k][rows] for k in keys}
        self.w["action_mask"] = t["action_mask"][rows].bool()

    def attach_objects(self, alternatives: int = 0, seed: int = 0) -> "LatentDataset":
        """Add ``obj_xy (4,)``, the named fruit's and container's xy (m) at the window's step
        (``policy.objects``; in memory, shared with later subsets). With ``alternatives = J >
        0`` each step-0 window also gets J other instructions drawn with ``seed`` and where the
        objects they name lie: ``alt_text``, ``alt_text_mask``, ``alt_obj_xy (J, 4)`` (other
        windows repeat their own). Returns ``self``."""
        t = self._t
        if "obj_xy" not in t:
            t["obj_xy"] = object_positions(self.meta["sources"]["demos"]["path"], t["episode"],
                                           t["step"], t["instruction_id"],
                                           self.meta["instructions"])
        if alternatives > 0 and ("alt_id" not in t or t["alt_id"].shape[1] != alternatives):
            demos, instructions = self.meta["sources"]["demos"]["path"], self.meta["instructions"]
            check(len(instructions) >= 2, "instructions", "at least two for alternatives",
                  len(instructions))
            n_u, own = len(instructions), t["instruction_id"]
            g = torch.Generator().manual_seed(seed)
            # another instruction id: own + k (mod U), k in [1, U); kept for the step-0 windows
            k = torch.randint(1, n_u, (len(own), alternatives), generator=g)
            drawn = (own[:, None] + k) % n_u
            first = torch.nonzero(t["step"] == 0).flatten()
            alt = own[:, None].repeat(1, alternatives)
            alt[first] = drawn[first]
            alt_xy = t["obj_xy"][:, None, :].repeat(1, alternatives, 1)
            for j in range(alternatives):
                alt_xy[first, j] = object_positions(demos, t["episode"][first], t["step"][first],
                                                    alt[first, j], instructions)
            t["alt_id"], t["alt_obj_xy"] = alt, alt_xy
        for k in OBJECT_KEYS:
            if k in t:
                self.w[k] = t[k][self.rows]
        return self

    def attach_pixels(self, size: int) -> "LatentDataset":
        """Add ``pixels (v, size, size, 3)`` uint8, the window's current camera frames
        downsampled (``policy.raw_visual``; in memory, shared with later subsets)."""
        t = self._t
        if "pixels" not in t:
            t["pixels"] = pixel_table(self.meta["sources"]["demos"]["path"], t["frame_episode"],
                                      t["frame_step"], size, tuple(self.meta["config"]["views"]))
        return self

    def subset(self, episodes) -> "LatentDataset":
        """The windows of some ``episodes``, sharing this dataset's tensors (no re-read)."""
        return LatentDataset(self.path, episodes, verify_sources=False, _tensors=self._t)

    @property
    def episodes(self) -> list[int]:
        return sorted(set(self.w["episode"].tolist()))

    def __len__(self) -> int:
        return len(self.rows)

    def __getitem__(self, i: int) -> dict:
        w = {k: v[i] for k, v in self.w.items()}
        u = int(w["instruction_id"])
        return {"z_obs": self.frames[w["obs_frame"]], "z_fut": self.frames[w["fut_frame"]],
                "actions": w["actions"], "action_mask": w["action_mask"], "proprio": w["proprio"],
                "text": self.text[u], "text_mask": self.text_mask[u],
                "episode": w["episode"], "step": w["step"],
                **({"obj_xy": w["obj_xy"]} if "obj_xy" in w else {}),
                **({"alt_text": self.text[w["alt_id"]],
                    "alt_text_mask": self.text_mask[w["alt_id"]],
                    "alt_obj_xy": w["alt_obj_xy"]} if "alt_id" in w else {}),
                **({"pixels": self._t["pixels"][w["obs_frame"]]} if "pixels" in self._t else {})}


class RepeatedWindows(Dataset):
    """``ds`` with every window starting before ``early_steps`` listed ``repeat`` times;
    ``rows (n,)`` maps to ``ds``'s index, ``early_share`` is those windows' share of draws."""

    def __init__(self, ds: LatentDataset, early_steps: int, repeat: int):
        check(isinstance(early_steps, int) and early_steps >= 0, "early_steps", "an int >= 0",
              early_steps)
        check(isinstance(repeat, int) and repeat >= 1, "early_repeat", "an int >= 1", repeat)
        self.ds = ds
        early = ds.w["step"] < early_steps
        reps = torch.where(early, repeat, 1)
        self.rows = torch.repeat_interleave(torch.arange(len(ds)), reps)
        self.early_share = float(reps[early].sum()) / max(len(self.rows), 1)

    def __len__(self) -> int:
        return len(self.rows)

    def __getitem__(self, i: int) -> dict:
        return self.ds[int(self.rows[i])]
