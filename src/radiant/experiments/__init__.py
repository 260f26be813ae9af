"""The paper's experiments: Table II (quality), Figs. 9-10 (latency), Fig. 13 (convergence), the fusion
ablation (Table III, Figs. 11-12), ``experiment paper`` with its HTML report, the baselines, profiling points."""
