"""One BLAS thread while a policy runs: the numpy scorer's products must not take the look-aheads'
cores.

Why. The numpy scorer (:mod:`agv_rl.policies.numpy_scorer`) multiplies a table of one row per AGV
by 64 x 64 weights at every decision. Above about 64 AGVs OpenBLAS splits such a product over its
threads, and its idle threads then spin for a while before they sleep. The guard's look-aheads run
right after, on threads of their own (:mod:`agv_rl.policies.completion`), and find a core taken.
On this project's 2-core machine, in a throwaway probe, two compiled look-ahead jobs took 0.95 ms
after one such product and 0.55 ms after none. With one BLAS thread they took 0.55 ms either way.
So ``ppo``'s rollouts lost time that Smith's rule's (which multiply nothing) did not.
``benchmarks/proposal_speed.py --reference blas-threads`` measures what this saves.

Loading a bundle therefore limits BLAS to one thread for the whole process, as it sets torch to
one thread (:func:`agv_rl.policies.ppo.load_bundle`). Code of your own that needs BLAS's threads
in the same process can raise the limit again: ``threadpoolctl.threadpool_limits(8, user_api="blas")``.
Without threadpoolctl (``pip install 'agv-rl[rl]'`` brings it) nothing is limited.
"""

from __future__ import annotations


def limit_blas_threads(threads: int = 1) -> bool:
    """Limit every loaded BLAS library to ``threads`` threads from now on; False where
    threadpoolctl is not installed (then nothing changes)."""
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:
        return False
    threadpool_limits(limits=threads, user_api="blas")
    return True
