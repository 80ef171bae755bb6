"""Pure design math: direct method, CDM, LPP, PZC, Tustin baseline, analysis, PFC,
identification."""
