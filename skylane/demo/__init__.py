"""``skylane demo``: the paper's experiment flown by the real parts (plan, world, clock, executor
hosts, processes, rogue, fast mode, report), with the options and progress they share in
:mod:`skylane.demo.types`."""
