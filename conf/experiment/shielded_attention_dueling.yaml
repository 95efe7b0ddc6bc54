# @package _global_
# Issue #21: `shielded_attention` with a dueling head (Q = V + A - mean(A)), one of the issue's
# untried ideas: the state's value learned apart from the actions' advantages, which differ
# little between lanes most of the time.
defaults:
  - shielded_attention

experiment_name: shielded_attention_dueling
agent:
  network:
    dueling: true
