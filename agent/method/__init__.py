"""The method of the paper, as pure algorithms: numpy (and OpenCV for pixels), no I/O, no clock.

Colour landmark detection (`vision`), the stochastic map (`stochastic_map`, the EKF of
Smith, Self and Cheeseman), map matching (`matching`, eq. 1–11 and the true Mahalanobis
error) and identification against a database of maps (`identify`). Inputs and outputs are
typed data (`agent.types`, `agent.models`); parameters come in as frozen dataclasses, parsed
elsewhere (`agent.runtime.settings`). It may import the contracts and `agent.models`, never
the runtime, the offline tools or `drivers`. Type-checked strictly.
"""
