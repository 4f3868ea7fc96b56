"""Estimators and controllers (pure numpy/scipy/osqp/filterpy; no transport)."""
