"""Many runs: the in-process engine, campaigns on Ray, and the tuning of the laws."""
