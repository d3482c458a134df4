"""The paper's reported numbers that our tables sit beside (success rates in %).

Our world is a small-scale analog (one UR5 pick-and-place task family in dm_control), not
LIBERO or RoboTwin: compare trends, not absolute values.
"""

# Table `tab:libero_plus` (zero-shot generalisation on LIBERO-Plus), LeapBot-WA row.
LIBERO_PLUS = {"camera": 33.8, "robot": 75.1, "language": 87.8, "lighting": 93.4,
               "background": 90.1, "noise": 54.7, "layout": 76.7, "avg": 73.1}
# Same table, the pixel-space baseline with the most similar size (Fast-WAM), for context.
LIBERO_PLUS_FASTWAM = {"camera": 16.4, "robot": 44.5, "language": 68.9, "lighting": 78.2,
                       "background": 53.7, "noise": 37.7, "layout": 60.7, "avg": 51.5}

# Table `tab:main_ablation` (LIBERO average success).
MAIN_ABLATION = {
    "base_jepa_no_isae": 89.4,       # no Robot-Mix JEPA, no ISAE
    "adapted_jepa_no_isae": 91.2,    # Robot-Mix JEPA, raw tokens
    "isae_no_sigreg": 91.4,          # Robot-Mix JEPA + ISAE without SIGReg
    "full": 92.0,                    # Robot-Mix JEPA + ISAE with SIGReg
}

# Table `tab:ablation_1` (semantic context and future prediction, LIBERO average success).
CONTEXT_ABLATION = {
    "no_semantic": 47.7,             # no semantic context stream
    "no_future": 90.7,               # semantic context, future-prediction weight 0
}                                    # its full row (lambda = 0.2) is MAIN_ABLATION["full"]

# Hardware-efficiency paragraph: 2.9B parameters, 546 ms per inference.
EFFICIENCY = {"params": 2.9e9, "latency_ms": 546.0}
