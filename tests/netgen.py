"""Random test networks, written as TOML text so they go through the real config loader."""

from __future__ import annotations

import numpy as np

V_NOM = 480.0
F_NOM = 60.0


def _toml_value(v: object) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, str):
        return f'"{v}"'
    if isinstance(v, dict):
        return "{ " + ", ".join(f"{k} = {_toml_value(x)}" for k, x in v.items()) + " }"
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    if isinstance(v, int):
        return repr(v)
    return repr(float(v))


def _table(path: str, body: dict, array: bool) -> list[str]:
    out = [f"[[{path}]]" if array else f"[{path}]"]
    subtables = []
    for k, x in body.items():
        if isinstance(x, list) and x and all(isinstance(i, dict) for i in x):
            subtables += [line for item in x for line in _table(f"{path}.{k}", item, True)]
        else:
            out.append(f"{k} = {_toml_value(x)}")
    return out + [""] + subtables


def to_toml(doc: dict) -> str:
    """Serialize the subset of TOML the configs use (tables, arrays of tables, inline tables)."""
    out = []
    for key, val in doc.items():
        if isinstance(val, list) and all(isinstance(i, dict) for i in val):
            for item in val:
                out += _table(key, item, True)
        else:
            out += _table(key, val, False)
    return "\n".join(out)


def random_network_doc(rng: np.random.Generator, mode: str, n_inv: int | None = None) -> dict:
    """A random connected network: 1–8 inverters, 0–3 load-only buses, heterogeneous gains.

    ``dispatch`` mode gets a dispatch computed from a random voltage profile (so a power-flow
    solution exists); ``droop`` mode gets set-points near the load share. The same generator
    state gives the same network in both modes.
    """
    n_inv = int(rng.integers(1, 9)) if n_inv is None else n_inv
    n_extra = int(rng.integers(0, 4))
    nb = n_inv + n_extra
    names = [f"b{k}" for k in rng.permutation(nb)]
    buses = []
    for k in range(nb):
        bus = {"name": names[k]}
        if rng.random() < 0.7:
            bus["load"] = {"p_w": rng.uniform(500, 15000), "q_var": rng.uniform(-1000, 8000)}
        buses.append(bus)
    lines = []
    for k in range(1, nb):  # random spanning tree
        j = int(rng.integers(0, k))
        lines.append((j, k))
    for _ in range(int(rng.integers(0, nb))):  # extra meshes
        a, b = rng.choice(nb, 2, replace=False)
        lines.append((int(a), int(b)))
    line_docs = []
    for a, b in lines:
        ln = {
            "from": names[a],
            "to": names[b],
            "r_ohm": rng.uniform(0.05, 2.0),
            "x_ohm": rng.uniform(0.2, 4.0),
        }
        if rng.random() < 0.3:
            ln["b_siemens"] = rng.uniform(0.0, 2e-4)
        line_docs.append(ln)
    inv_bus = rng.permutation(nb)[:n_inv]
    total_p = sum(b.get("load", {}).get("p_w", 0.0) for b in buses)
    total_q = sum(b.get("load", {}).get("q_var", 0.0) for b in buses)
    invs = []
    for i in range(n_inv):
        invs.append(
            {
                "name": f"G{i}",
                "bus": names[int(inv_bus[i])],
                "kp": 10 ** rng.uniform(-4.3, -3.3),
                "kv": 10 ** rng.uniform(-4.3, -3.0),
                "wf": rng.uniform(20, 200),
            }
        )
    # everything above is the network; only what follows depends on the mode
    if mode == "droop":
        for inv in invs:
            inv["p_w"] = total_p / n_inv * rng.uniform(0.8, 1.2)
            inv["q_var"] = total_q / n_inv * rng.uniform(0.8, 1.2)
            inv["e0_v"] = V_NOM * rng.uniform(0.99, 1.02)
            inv["f0_hz"] = F_NOM + rng.uniform(-0.05, 0.05)
    doc = {
        "system": {"name": "random", "frequency_hz": F_NOM, "voltage_v": V_NOM},
        # capacitive loads and pi sections at inverter buses are beyond the dynamic level (yet)
        "model": {"fidelity": "quasi_static"},
        "droop": {"kp": 5e-4, "kv": 5e-4, "wf": 75.4},
        "operating_point": {"mode": mode},
        "buses": buses,
        "lines": line_docs,
        "inverters": invs,
    }
    if mode == "dispatch":
        from droopdesign.config import parse_config
        from droopdesign.network import build_network

        for inv in invs:
            inv["p_w"], inv["q_var"] = 0.0, 0.0
        net = build_network(parse_config(to_toml(doc)))
        v = V_NOM * rng.uniform(0.97, 1.03, n_inv) * np.exp(1j * rng.uniform(-0.05, 0.05, n_inv))
        s = v * np.conj(net.y_reduced @ v)
        for i, inv in enumerate(invs):
            inv["p_w"], inv["q_var"] = float(s[i].real), float(s[i].imag)
    return doc


def without_capacitance(doc: dict) -> dict:
    """`doc` (a `random_network_doc`) with inductive loads and lines without charging: the
    dynamic levels do not model shunt capacitance yet. Modified in place and returned."""
    for bus in doc["buses"]:
        if "load" in bus:
            bus["load"]["q_var"] = abs(bus["load"]["q_var"])
    for line in doc["lines"]:
        line.pop("b_siemens", None)
    return doc
