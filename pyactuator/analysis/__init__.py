"""Stage 5, analyses of a solution: ``energy`` (power and energy on every bond, paper
section 4.2), ``bondgraph`` (the bond graph of what is simulated), ``validation`` (the
validation cases of ``pyactuator validate``)."""
