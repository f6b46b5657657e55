"""The controllers (paper section 4): the pd and mcg laws and their registry ``LAWS`` (``laws``), the
mcg law's arm channel (``arm_channel``), command shaping (``shaping``), attitude command and
feed-forward (``attitude``), the payload-mass RLS (``estimation``), what a law sees of the
scenario (``reference``), and gains files (``gains_file``).
"""
