"""swarmtrack evaluation: real services over the bus, scored against simulator ground truth."""
