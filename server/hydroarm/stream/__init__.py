"""The setpoint stream in a process of its own (``node``), its entry point (``process``), the
front's handle on it (``client``) and what they say to each other (``protocol``).

Kept free of heavy imports: the stream process imports this package before it sets its
scheduling.
"""
