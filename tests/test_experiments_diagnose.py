"""The localization probe learns a position that is plainly in the tokens, and not one that is
absent; the report lists every figure."""

import torch

from experiments.diagnose import fit_probe, write_report


def _tokens(n, informative, seed=0):
    """n scenes of 16 tokens (4x4 grid); one token per scene carries a marker; Y = its (x, y)."""
    g = torch.Generator().manual_seed(seed)
    X = torch.randn(n, 16, 4, generator=g) * 0.1
    where = torch.randint(16, (n,), generator=g)
    if informative:
        X[torch.arange(n), where, 0] += 3.0
    Y = torch.stack([(where % 4).float(), (where // 4).float()], -1)[:, None] * 0.1
    return X, Y


def test_probe_finds_a_visible_marker_and_not_an_invisible_one():
    torch.set_num_threads(1)
    X, Y = _tokens(700, informative=True)
    seen = fit_probe(X, Y, n_train=500, n_test=200, steps=400)
    assert seen["heldout_error_m"] < 0.5 * seen["mean_baseline_m"], seen
    X, Y = _tokens(700, informative=False)
    blind = fit_probe(X, Y, n_train=500, n_test=200, steps=400)
    assert blind["heldout_error_m"] > 0.8 * blind["mean_baseline_m"], blind


def test_report_lists_every_figure(tmp_path):
    sens = {"episodes": 4, "expert_spread_rad": 0.5, "policy_spread_rad": 0.1,
            "error_to_expert_rad": 0.4, "change_swapped_observation_rad": 0.02,
            "change_swapped_instruction_rad": 0.03, "expert_change_between_episodes_rad": 0.6}
    row = {"n_train": 200, "heldout_error_m": 0.15, "train_error_m": 0.02, "mean_baseline_m": 0.16}
    report = {"command": "python -m experiments.diagnose --scale toy",
              "sensitivity": sens,
              "probe": {"view": "wrist", "n_test": 400, "results": {"isae": [row]}}}
    json_path, md_path = write_report(report, tmp_path / "diag")
    md = md_path.read_text()
    assert "0.020" in md and "0.150 (train 0.020)" in md and "200 layouts" in md
    assert json_path.exists() and "--scale toy" in md


class _FX:
    """A 'JEPA' whose 16 tokens (4x4 grid) carry a marker where the frame has a bright pixel."""

    grid = (1, 4, 4)

    def encode(self, clips):  # (b, 1, 4, 4, 3) uint8 -> (b, 1, 16, 4)
        x = clips[:, 0].float().reshape(len(clips), 16, 3) / 255
        return torch.cat([x, torch.zeros(len(clips), 16, 1)], -1)[:, None]


class _ISAE:
    def __init__(self, keep):
        self.keep, self.cfg = keep, type("C", (), {"d_z": 2})()

    def encode(self, tokens):  # (b, 16, 4) -> mu, logvar (b, 16, 2)
        mu = tokens[..., :2] * (1.0 if self.keep else 0.0) + 0.01 * torch.randn(*tokens.shape[:2], 2)
        return mu, torch.zeros_like(mu)


def test_isae_localization_ranks_a_lossy_latent_below_the_tokens():
    import numpy as np

    from experiments.diagnose import isae_localization

    torch.set_num_threads(1)
    g = torch.Generator().manual_seed(0)
    n = 600
    where = torch.randint(16, (n,), generator=g)
    frames = np.zeros((n, 4, 4, 3), np.uint8)
    frames.reshape(n, 16, 3)[np.arange(n), where.numpy(), 0] = 255
    Y = torch.stack([(where % 4).float(), (where // 4).float()], -1)[:, None] * 0.1
    rows = isae_localization(frames, Y, _FX(), {"keeps": (_ISAE(True), {"lambda_iso": 0}),
                                                "loses": (_ISAE(False), {"lambda_iso": 1})},
                             n_train=450, n_test=150, steps=300)
    err = {r["name"]: r["heldout_error_m"] for r in rows}
    assert list(err) == ["JEPA tokens", "keeps", "loses"]
    base = rows[0]["mean_baseline_m"]
    assert err["JEPA tokens"] < 0.5 * base and err["keeps"] < 0.5 * base, rows
    assert err["loses"] > 0.8 * base, rows
    assert rows[2]["settings"] == {"lambda_iso": 1}


def test_report_has_the_isae_table(tmp_path):
    row = {"name": "isae-abc", "settings": {"lambda_iso": 0.05, "beta_max": 0.001},
           "heldout_error_m": 0.06, "train_error_m": 0.011, "mean_baseline_m": 0.167}
    report = {"command": "diag", "isae_probe": {"view": "wrist", "n_train": 800, "n_test": 190,
                                                "rows": [row]}}
    md = write_report(report, tmp_path / "d")[1].read_text()
    assert "| isae-abc | lambda_iso 0.05, beta_max 0.001 | 0.060 | 0.011 |" in md
    assert "800 train / 190 held-out" in md and "0.167" in md


def test_first_grasp_expert_closes_on_the_fruit_and_a_blind_agent_does_not():
    import numpy as np

    from experiments.diagnose import first_grasp
    from leapbot_lite.sim import Expert, WorldConfig

    class Blind:  # holds the start pose and closes the gripper at step 3
        needs_images = False

        def reset(self, env, obs):
            self.q, self.t = np.asarray(obs["proprio"][:6], np.float32), 0

        def act(self, obs):
            self.t += 1
            return np.append(self.q, 1.0 if self.t > 3 else 0.0).astype(np.float32)

    cfg = WorldConfig.preset("toy")
    cfg.max_steps = 12
    blind = first_grasp(lambda env: Blind(), cfg, episodes=2)
    assert [r["close_step"] for r in blind["episodes"]] == [3, 3]
    assert blind["within_2cm"] == 0 and blind["miss_m_median"] > 0.05, blind
    cfg.max_steps = 80
    expert = first_grasp(Expert, cfg, episodes=2)
    assert expert["within_2cm"] == 2 and all(r["success"] for r in expert["episodes"]), expert
    assert expert["successes"] == 2 and blind["successes"] == 0
    cfg.max_steps = 12
    chosen = first_grasp(lambda env: Blind(), cfg, seeds=[3, 11])  # e.g. a policy's training scenes
    assert [r["seed"] for r in chosen["episodes"]] == [3, 11]
