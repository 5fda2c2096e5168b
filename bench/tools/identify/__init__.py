"""Plant identification from CAN logs: read and align a log (logs.py), simulate the plant's own
kernel open loop against the logged commands (kernel.py), fit its uncertain parameters with
confidence intervals (fit.py), write the preset and the report (output.py). truth.py makes
logs of a plant whose parameters are known, through the DBC, to prove the fit on."""
