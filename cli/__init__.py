"""repbench cli: the `repbench` click commands, and nothing but the command line.

Each command parses and checks its options, then calls the bench (`repbench.bench`) or the
datasets (`repbench.datasets`); bad input leaves as a message and exit code 2.
"""
