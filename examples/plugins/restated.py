"""The thesis's estimation-error trigger (2.69) written again as a user would, from the formula and not from
etswarm's code: a plug-in (docs/guide/plugins.md) that gives the built-in trigger's run bit for bit.

Use it with ``trigger.kind = "restated:again"`` and this folder on the path (or beside the scenario)."""

import math

import etswarm


@etswarm.trigger(params={"sigma": 0.5, "delta_bar": 1.0, "epsilon": 0.3, "lambda_m": 0.0, "n_robots": 0.0})
def again(k, t, xhat, last, x_own, i, params, state):
    s = 0.0
    for j in range(xhat.shape[0]):
        for d in range(xhat.shape[1]):
            diff = last[j, d] - xhat[j, d]
            s += diff * diff
    n = params[4]
    level = params[0] * params[1] / (n * n) * math.exp((params[3] + params[2]) * t)
    dn = math.sqrt(s)
    return dn > 0.0 and dn >= level, level
