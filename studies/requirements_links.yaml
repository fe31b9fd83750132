# On which links (rate, loss) does each requirement of the paper example still hold under lean?
#   python benchmarks/study_links.py --study studies/requirements_links.yaml
# Distributed (in-process runs have no links): every cell is one free-running run across emulated hosts
# (run.py --mode free --hosts per-vessel --unlimited-shore --group vessel --communication lean, recorded by
# parts) with the loss and rate on every host link; the requirements are scenarios/paper_example.yaml's,
# evaluated on each bag as check does. Kept small (four cells of 40 s of fleet time, a few minutes); the
# result table is in docs/communication.md.
links:
  modes: [lean]
  duration: 40
  window_start: 20
  loss: [0, 5]
  rates: [32, 16]
