"""Learners wrapped by behavior modules: NGnet, DCOB, wire-fitting, Peng's Q(lambda), Dyna-MG."""
