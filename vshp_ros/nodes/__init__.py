"""Node logic as plain Python: inputs, outputs, period and step, knowing nothing of transport."""
