"""Evaluation-only code: the benchmark's layouts, visibility measurements and oracle policies.

Nothing here runs on the vehicle. The benchmark (services/mission/benchmark.py) and the CLI
(`uvla visibility`, `uvla bench success`) import it; no service of the stack does, and a test
(tests/mission/test_evaluation.py) checks that: an oracle that leaked into the stack would read
the ground truth a real vehicle never has.

    generators.py   seed -> a procedural layout per task family (Scenario + mission + MissionSpec)
    visibility.py   the largest range at which each object kind stands out of the water, per NTU
    oracles.py      the two ceilings: a map oracle and a perception oracle, as cerebellum executors
"""
