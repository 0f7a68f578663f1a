"""Parameter studies on dask.distributed (`dualarm sweep`): the sweep file
(spec), one run on a worker (task), the results on disk (store), the cluster
and the progress (runner), the plots (plots)."""
