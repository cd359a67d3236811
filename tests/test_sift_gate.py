import threading
import time

from llha_cli.sift_gate import PixelGate


def test_work_over_the_budget_waits_and_one_large_job_always_runs():
    gate = PixelGate(budget=100)
    order = []

    def job(name, pixels, hold):
        with gate.admit(pixels):
            order.append(("start", name))
            time.sleep(hold)
            order.append(("end", name))

    with gate.admit(500):  # alone, far over the budget: admitted
        assert gate.in_use == 500
    a = threading.Thread(target=job, args=("a", 80, 0.2))
    b = threading.Thread(target=job, args=("b", 80, 0.0))
    a.start()
    time.sleep(0.05)
    b.start()
    a.join()
    b.join()
    assert order == [("start", "a"), ("end", "a"), ("start", "b"), ("end", "b")]  # b waited for a
    small = [threading.Thread(target=job, args=(n, 40, 0.1)) for n in "cd"]
    for t in small:
        t.start()
    time.sleep(0.05)
    assert gate.in_use == 80  # both fit the budget: side by side
    for t in small:
        t.join()
    assert gate.in_use == 0
