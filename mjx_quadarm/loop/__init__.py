"""The closed loop, written once (``closed_loop``), and what flies on it: scenarios (``scenarios``),
Monte-Carlo vehicles, noise and gusts (``montecarlo``), metrics accumulated in the scan
(``metrics``), the tuning loss's terms (``loss``), whole rollouts (``rollout``) and result column
names (``columns``).
"""
