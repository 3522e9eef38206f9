"""The privileged oracle: an exact shortest path to every goal. An upper bound, not rankable."""

from con_bench.experts import OracleExpert


class Oracle(OracleExpert):
    name = "oracle"


def make_agent(spec):
    return Oracle()
