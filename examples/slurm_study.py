"""The reference study on a SLURM cluster, through dask-jobqueue's
``SLURMCluster`` (``pip install 'jaxwave[dask]' dask-jobqueue``): each SLURM
job runs ``--workers-per-job`` Dask workers of one thread each, and this
script is the client, which writes OUT (rerun the same command to resume).

    python examples/slurm_study.py --out study/ --jobs 8 [--partition NAME] [--account NAME]

This example is not run by the tests: it needs a SLURM cluster.
"""

import argparse

from distributed import Client

from jaxwave.study import study


def main():
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--out", required=True, help="the study's folder, on a file system this host writes")
    parser.add_argument("--jobs", type=int, default=8, help="SLURM jobs (each a node's share of workers)")
    parser.add_argument("--workers-per-job", type=int, default=8, help="Dask workers per job, one pulse each")
    parser.add_argument("--memory", default="32GB", help="memory per job")
    parser.add_argument("--walltime", default="04:00:00", help="per job")
    parser.add_argument("--partition", default=None)
    parser.add_argument("--account", default=None)
    args = parser.parse_args()
    from dask_jobqueue import SLURMCluster
    cluster = SLURMCluster(cores=args.workers_per_job, processes=args.workers_per_job, memory=args.memory,
                           walltime=args.walltime, queue=args.partition, account=args.account)
    cluster.scale(jobs=args.jobs)
    with cluster, Client(cluster) as client:
        results = study(args.out, client=client)
    for label, result in results.items():
        print(label, [claim["verdict"] for claim in result["claims"]])


if __name__ == "__main__":
    main()
