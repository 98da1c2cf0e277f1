"""The operator's ``swarmtrack`` command: ``up``, ``router``, ``record``, ``replay``, ``info``."""
