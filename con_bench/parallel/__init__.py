"""Where jobs run: the local process pool (``local``) and the Ray backend (``ray_cluster``), with the
same job functions, so a run's records do not depend on the backend."""
