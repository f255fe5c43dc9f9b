"""The paper's own numbers, to print beside ours (B. Ou and F. Dümbgen, *Can Tabular Foundation
Models Guide Exploration in Robot Policy Learning?*; the LaTeX source's Table I, the ranking
figure's caption and the top-1 table). Typed in from the paper: references, not results."""

from __future__ import annotations

#: Table I (1M environment steps, 5 seeds): (mean final return, "Std (%)", "Steps (%)" to 90% of
#: final, as a percent of the 1M budget) per environment and variant.
TABLE1 = {
    "HalfCheetah-v5": {"tfms3": (9863.4, 40.5, 62.7), "oneshot": (9576.9, 37.7, 68.0),
                       "random": (9686.3, 38.4, 66.0), "td3": (9624.1, 39.6, 71.3)},
    "Ant-v5": {"tfms3": (5608.2, 6.1, 63.0), "oneshot": (5419.8, 8.4, 70.1),
               "random": (5386.9, 20.8, 69.2), "td3": (5279.6, 22.5, 71.6)},
    "Humanoid-v5": {"tfms3": (5350.9, 7.4, 38.0), "oneshot": (5271.2, 16.6, 43.0),
                    "random": (5245.2, 12.4, 48.0), "td3": (5127.6, 13.7, 48.0)},
}
TABLE1_STEPS = 1_000_000

#: The ranking figure's two panels (HalfCheetah-v5): Spearman between the surrogate's predictions
#: and the ground-truth returns of the N = 256 screened candidates, at these training steps.
SPEARMAN_PANELS = {190_000: 0.7260, 490_000: 0.9703}

#: The top-1 table: where the surrogate's pick ranks by true return, % of diagnostics in the
#: top 0-20 / 20-40 / 40-100 % (over all evaluation steps, 3 seeds), and a random pick's.
TOP1 = (63.5, 28.2, 8.2)
TOP1_RANDOM = (20.0, 20.0, 60.0)
