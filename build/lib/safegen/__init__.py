"""safegen: safe-learning controllers from Cong Li's dissertation, declared in CasADi, generated to C."""
__version__ = "0.1.0"
