"""The paper's published numbers: Tables 2, 3 and 4, the section each belongs to, our notes.

:data:`PAPER_TABLES` is transcribed from Tables 2, 3 and 4 of the paper, in its convention
(sums over 1 kHz samples of the pitch error in rad, no dt; reward eqs. 9-11). Table 3 gives
only the traditional ADRC (taken as b = 12, the paper's fixed gains) and DDPG-ADRC. The suite
puts them in results.json (:mod:`.suite`), the report beside ours (:mod:`.report`).
"""

from __future__ import annotations


def _col(itae: float, itse: float, iae: float, reward: float) -> dict:
    return {"itae": itae, "itse": itse, "iae": iae, "reward": reward}


#: The paper's Tables 2-4, paper convention.
PAPER_TABLES: dict[str, dict[str, dict]] = {
    "paper-step": {
        "mpc-b12": _col(9.5016, 0.0664, 13.895, 24470),
        "mpc-b13": _col(13.047, 0.2393, 22.555, 22230),
        "mpc-b14": _col(10.629, 0.2504, 20.976, 22010),
        "mpc-b15": _col(14.049, 0.2781, 24.614, 21459),
        "adrc-b12": _col(9.4512, 0.19384, 18.868, 21943),
        "adrc-b13": _col(9.4512, 0.19337, 18.868, 21949),
        "adrc-b14": _col(9.4512, 0.19293, 18.868, 21956),
        "adrc-b15": _col(9.4512, 0.19252, 18.868, 21966),
        "ddpg-adrc": _col(9.357, 0.1848, 18.273, 22010),
    },
    "paper-gust": {
        "adrc-b12": _col(11.971, 0.2064, 20.73, 21829),
        "ddpg-adrc": _col(11.87, 0.1848, 20.131, 21904),
    },
    "paper-sweep": {
        "mpc-b12": _col(375.85, 41.985, 192.85, -19203),
        "mpc-b13": _col(361.27, 38.145, 188.61, -18821),
        "mpc-b14": _col(351.32, 35.623, 186.37, -18513),
        "mpc-b15": _col(344.28, 33.911, 185.33, -18267),
        "adrc-b12": _col(288.38, 23.772, 155.2, -16996),
        "adrc-b13": _col(288.62, 23.811, 155.25, -17027),
        "adrc-b14": _col(288.89, 23.856, 155.31, -17071),
        "adrc-b15": _col(289.18, 23.905, 155.38, -17104),
        "ddpg-adrc": _col(286.3, 23.456, 154.25, -16946),
    },
}
TABLE_OF = {"paper-step": ("Table 2", "4.1, step with internal disturbance"),
            "paper-gust": ("Table 3", "4.2, external disturbance (gust)"),
            "paper-sweep": ("Table 4", "4.3, sine sweep")}  # fmt: skip
PAPER_NOTES = {
    "paper-gust": "The paper's Table 3 repeats Table 2's DDPG-ADRC ITSE (0.1848) exactly, probably a copy slip; "
    "its text gives the ITSE gain as 10.4 %, which 0.2064 -> 0.1848 matches.",
    "paper-sweep": "The paper gives no sweep parameters (ours: 10 deg, 0.1 to 1 Hz over 5 s, see the scenario); "
    "its rewards are negative where ours are positive while its ITAE is lower: the two sweeps are different "
    "experiments, so neither the figures nor the percent differences compare, at most the ranking.",
}
