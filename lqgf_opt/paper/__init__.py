"""Reproduction of Cheng & Tang's paper: its figures, its claims and its errata.

Everything here is specific to the paper.  The generic tools it uses, the
closed form (:mod:`lqgf_opt.closed_form`), the stacked program
(:mod:`lqgf_opt.stacked`), the cross-check (:mod:`lqgf_opt.verify`) and the
simulation (:mod:`lqgf_opt.simulation`), work on any problem.  The paper's
problem files are shipped in ``problems/`` as package data.
"""
