"""The commented example config that ``droopdesign init`` writes: the reference paper's case I
with every table, each key commented with its unit and default (the reference of every key is
docs/config.md)."""

from __future__ import annotations

#: The example, TOML text. Keys that cannot be used together with the active ones are shown
#: commented out (``# key = value``); every active key is accepted by `load_config`.
EXAMPLE_TOML = """\
# droopdesign config: the reference paper's case I (Saadeh & McCann, Table I): three
# droop-controlled inverters, three buses, a constant-impedance load at each inverter's bus.
# Written by `droopdesign init`; every table and key is described in docs/config.md.
# Try: droopdesign analyze <this file>; droopdesign simulate <this file>.

[system]
name = "Paper case I"          # free text (default "unnamed system")
frequency_hz = 60.0            # Hz, nominal frequency f0 (required; line reactances are at f0)
voltage_v = 480.0              # V, nominal line-to-line rms voltage (required, >= 1)

[model]
fidelity = "dynamic_network"   # quasi_static | dynamic_network | dynamic_network_epll
                               # (default dynamic_network): the small-signal model trusted
trust_threshold = 0.2          # fraction (default 0.2): quasi-static vs dynamic decay-rate gap
compare_levels = true          # default true; false (quasi_static only) skips the dynamic level
# node_capacitance_f = 1e-6    # F (default: none, buses without a source are eliminated)
dense_max_states = 700         # default 700: a level with more states computes only its
                               # rightmost modes (few-modes path, certified)
few_modes = 60                 # default 60: modes computed on the few-modes path
# dense_memory_gib = 4.0       # GiB (default 4): a dense fallback above it is refused
# epll_harmonics = 1           # 0-3 (default 1), dynamic_network_epll only
# epll = { a0_v = 678.82, k1 = 200.0, xi = 0.85, wn_rad_s = 200.0 }  # dynamic_network_epll only

[droop]                        # defaults for every inverter's gains
kp = 0.0005                    # rad/s per W, frequency droop (> 0)
kv = 0.0005                    # V per var, voltage droop (> 0, V in voltage_basis)
wf = 75.4                      # rad/s, power-measurement low-pass corner (> 0)
voltage_basis = "line_to_line_rms"   # line_to_line_rms | phase_rms | phase_peak (default
                                     # line_to_line_rms): the voltage E of the droop law
setpoint = "step"              # step | filtered (default step): P0, Q0 added after the
                               # measurement low-pass (the paper's law) or before it

[operating_point]
mode = "dispatch"              # dispatch | droop (required in this table; default dispatch
                               # when the table is absent)
max_residual_rel = 0.05        # fraction of the largest dispatched |S| (default 0.05)

[[buses]]
name = "1"                     # any printable name, at most 200 characters (required)
load = { p_w = 11059.0, q_var = 6128.0 }   # W (>= 0) and var at the nominal voltage (optional)

[[buses]]
name = "2"
load = { p_w = 14061.0, q_var = 6183.0 }

[[buses]]
name = "3"
load = { p_w = 7025.0, q_var = 3462.0 }

[[lines]]
from = "1"                     # bus name (required)
to = "2"                       # bus name (required, not `from`)
r_ohm = 1.5                    # ohm per phase (required, >= 0)
x_ohm = 3.0                    # ohm per phase at f0 (required, >= 0; |r + jx| >= 1e-6)
b_siemens = 0.0                # S, total shunt susceptance of the pi section (default 0)
# name = "1-2"                 # default "<from>-<to>" ("<from>-<to>#2" for a parallel line)

[[lines]]
from = "1"
to = "3"
r_ohm = 0.25
x_ohm = 1.0

[[lines]]
from = "2"
to = "3"
r_ohm = 0.5
x_ohm = 4.0

[[inverters]]
name = "DG1"                   # any printable name, at most 200 characters (required)
bus = "1"                      # bus name, one inverter per bus (required)
p_w = 11073.0                  # W: dispatched P (dispatch mode) or set-point P0 (droop mode)
q_var = 5996.0                 # var: dispatched Q or set-point Q0 (required)
rating_va = 20000.0            # VA, rated apparent power (default: none)
coupling_r_ohm = 0.0           # ohm, coupling impedance to the bus (default 0)
coupling_x_ohm = 0.0           # ohm at f0 (default 0)
# kp = 0.0005                  # rad/s per W (default [droop] kp); likewise kv, wf
# e0_v = 480.0                 # V, droop mode only (default: nominal voltage)
# f0_hz = 60.0                 # Hz, droop mode only (default: system frequency)
# filter = { lf_h = 1.35e-3, rlf_ohm = 0.1, cf_f = 5e-5 }   # the real inverter's LC filter
# control = { kpv = 0.05, kiv = 390.0, kpc = 10.5, kic = 16e3, feedforward = 0.75, rv_ohm = 0.0, lv_h = 0.0 }
#                              # and its inner loops (fidelity inverter_dynamics; default none)
# grid_following = { kp_pll = 0.37, ki_pll = 33.0, wlp_rad_s = 1000.0, kpc = 1.33, kic = 62.8 }
#                              # a grid-following unit instead (needs coupling_x_ohm > 0)

[[inverters]]
name = "DG2"
bus = "2"
p_w = 13951.0
q_var = 5538.0
rating_va = 20000.0

[[inverters]]
name = "DG3"
bus = "3"
p_w = 7123.0
q_var = 4296.0
rating_va = 20000.0

# The paper's scenario: at t = 0.5 s, +10 % P set-point of DG2 and +10 % Q set-point of DG3,
# started from the computed equilibrium.
[simulation]
backend = "phasor"             # phasor | emt (default phasor; the paper used emt)
fidelity = "dynamic_network"   # the phasor model / the level judging an emt run
                               # (default [model] fidelity)
measurement = "lowpass"        # lowpass | epll (default: the level's; epll with emt, or with
                               # phasor at dynamic_network_epll)
solver = "cvodes"              # cvodes | scipy (default cvodes)
t_end_s = 1.0                  # s (default 1.0)
dt_s = 0.0005                  # s, output step (default 5e-4, <= t_end_s, <= 2e6 points)
rtol = 1e-8                    # relative tolerance (default 1e-8, <= 1e-2)
atol = 1e-6                    # absolute tolerance, state units (default 1e-6)
epll = { a0_v = 678.8225099390856, k1 = 200.0, xi = 0.85, wn_rad_s = 200.0 }  # the defaults
                               # (V, 1/s, -, rad/s; A0 = 480*sqrt(2)), for measurement = "epll"

[[simulation.events]]
t_s = 0.5                      # s, 0 <= t_s < t_end_s (required)
inverter = "DG2"               # the inverter of a set-point step
p_step_rel = 0.10              # fraction of |P0| (> -1); or q_step_rel, p_step_w (W),
                               # q_step_var (var); or load_scale (factor >= 0, with bus = "..."),
                               # or trip = true (with line = "...")

[[simulation.events]]
t_s = 0.5
inverter = "DG3"
q_step_rel = 0.10              # fraction of |Q0| (> -1)

[sweep]
method = "grid"                # grid | random | lhs (default grid)
fidelity = "dynamic_network"   # default [model] fidelity
eigenvalues = true             # store every eigenvalue (default true)
margins = "all"                # all | counted (default all)
simulate = false               # also run [simulation] at every point (default false)
# samples = 1000               # random / lhs only (required there)
# seed = 0                     # random / lhs only (default 0)
# count_min_share = 0.1        # margins = "counted" only (default 0.1)
# simulate_backend = "phasor"  # simulate = true only (default phasor)
# chunk_size = 10000           # points per result file (default: from the sweep's size)
# out = "results/example/sweep"  # default results/<config name>/sweep

[[sweep.axes]]
param = "kp"                   # kp | kv | wf | load_scale | impedance_scale | p_w | q_var
min = 0.0001                   # units of param (rad/s per W here)
max = 0.002                    # > min, same units
points = 5                     # grid only (>= 2)
spacing = "log"                # linear | log (default linear)
# inverter = "DG1"             # kp, kv, wf: one inverter (default all, one shared value);
                               # p_w, q_var: required
# bus = "2"                    # load_scale only (default every bus with a load)
# line = "1-2"                 # impedance_scale only (default every line)
# values = [1e-4, 5e-4]        # grid only, instead of min, max, points, spacing

[design]
objective = "max_damping"      # max_damping | max_decay | region | place | pareto | max_region | response
method = "ipopt"               # ipopt | scipy | optuna | lmi (default ipopt)
fidelity = "dynamic_network"   # default [model] fidelity
kp = 0.0005                    # rad/s per W: a number is fixed, [lo, hi] a band
kv = 0.0005                    # V per var (default: the inverters' values, fixed)
wf = [20.0, 300.0]             # rad/s band (hi/lo <= 1e4)
per_inverter = ["wf"]          # gains that may differ between inverters (default [])
starts = 2                     # ipopt starts (default 6)
seed = 0                       # integer >= 0 (default 0)
count_min_share = 0.1          # share a mode needs to count (default 0.1)
load_step_rel = 0.1            # load step for the sharing figures (default 0.1)
validate = ["phasor"]          # phasor | emt | emt_epll (default ["phasor"])
lmi_iterations = 8             # lmi method only (default 8)
trials = 200                   # optuna trials / scipy generations (default 200)
# frequency_droop_hz = 0.5     # Hz at rated power, instead of kp (needs rating_va)
# voltage_droop_v = 10.0       # V at rated reactive power, instead of kv (needs rating_va)
# sigma_min = 20.0             # 1/s, objective = "region" only (default 0)
# zeta_min = 0.2               # objective = "region" only (default 0)
# targets = [[-40.0, 100.0]]   # 1/s, objective = "place" only
# sampler = "tpe"              # optuna: tpe | cmaes | nsga2 | random (default tpe; nsga2 for pareto)
# storage = "study.db"         # optuna: RDB URL or journal file (default in the output folder)
# pareto = ["min_damping", "kp"]   # objective = "pareto" only
# robust = { load_pct = 10.0, impedance_pct = 10.0, max_vertices = 64 }  # LMI certificate (%)
# scenario_set = { load_scale = [0.5, 1.5], load_points = 5, line_outages = true }  # worst case
# scenarios = [{ name = "peak", load_scale = 1.3, set_points = [{ inverter = "DG1", p_w = 1.2e4 }] }]
# performance = { settling_time_s = 0.2, overshoot_pct = 60.0, f_peak_mhz = 150.0 }  # limits (docs/metrics.md)
"""
