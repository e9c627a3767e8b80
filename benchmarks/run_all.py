"""Run every benchmark and print their tables (copy them into docs/benchmarks.md). The learning-per-second
sweep (`sweep_help_ppo.py`, ~15 minutes on one core) runs on its own."""

import bench_engine
import bench_env
import bench_help_train
import bench_objectnav3d
import bench_rearrangement_engine
import bench_sweep
import bench_train

if __name__ == "__main__":
    bench_env.main()
    print()
    bench_engine.main()
    print()
    bench_rearrangement_engine.main()
    print()
    bench_objectnav3d.main()
    print()
    bench_train.main()
    print()
    bench_help_train.main()
    print()
    bench_sweep.main()
