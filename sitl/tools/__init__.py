"""Offline helpers on the plant: the open-loop demo flight and the propeller coefficient fit."""
