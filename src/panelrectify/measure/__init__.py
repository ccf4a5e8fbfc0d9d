"""Luminance measurement of every panel pixel (issue #10): noise model, pixel PSF, footprints, the
flux estimator and the floor it is judged against. (Placeholder package file of the estimator's
branch; the lum-sim branch owns the public lazy exports.)"""
