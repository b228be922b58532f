"""impactgym detection: detectors, their features and models, the detection wrapper and the dataset reader.

- :class:`Detection` and :class:`Detector`: the contract every detector follows (docs/design.md section 5).
- :func:`default_detector`: the recommended stack, the fused classifier (IMU spectrum plus the
  momentum observer's residual) on the observer's contact events, with one decision rule
  (:class:`ContactDetector`, :class:`ContactEvents`, :class:`DecisionSettings`; docs/contact_detection.md).
- :class:`SpectrumDetector`: the IMU paper's real-time material classifier (gravity-compensated
  acceleration magnitude, amplitude spectrum of a 4096-sample window every 1 ms, MLP);
  ``SpectrumDetector.pretrained()`` loads the model shipped in ``detection/weights``.
- :class:`MomentumObserver`: the model-based generalised-momentum observer on the joint streams
  (whether the arm touches something; its residual gives :class:`ContactDetector` its contact events).
- :class:`DetectionWrapper`: runs a detector on an env and puts its output in ``info["detection"]``.
- :class:`ModalDetector`: the modal paper's accelerometer detector (320-sample windows at 3.2 kHz,
  peak-frequency modal estimation in ``detection.modal``, BP networks trained by Levenberg-Marquardt
  in ``detection.bpnet``): collision, the part it is on and its direction, every 0.05 s.
- ``detection.datasets`` reads the HDF5 files that ``impactgym-dataset`` writes;
  ``detection.training`` turns them into labelled windows, ``detection.model`` trains and saves.
"""

from __future__ import annotations

from detection.arx import ARDetector, ExternallyDependentAR, OrderSelection, decimate, select_order
from detection.base import NO_COLLISION, Detection, Detector
from detection.bpnet import Architecture, BPNetwork, BPNetworkError, LMSettings, train_network
from detection.contact import ContactDetector, SpectrumEvidence, default_detector
from detection.datasets import DatasetError, Experiment, ExperimentInfo, ImpactDataset, Windows, sliding_windows
from detection.decision import DecisionSettings, EvidenceRule
from detection.events import ContactEvents, ContactEventSettings
from detection.features import SlidingSpectrum, SpectrumSettings, amplitude_spectra
from detection.fused import FusedClassifier, FusedModel, FusedSettings, load_fused_model, save_fused_model
from detection.fuzzy import FUZZY_OBS_KEYS, FuzzyDetector, TakagiSugeno, grid_premises
from detection.gravity import GravityCompensation
from detection.modal import ModalEstimate, ModalSettings, estimate_modes, window_spectra
from detection.modal_detector import ModalDetector, ModalModels
from detection.model import CLASSES, ModelError, SpectrumModel, load_model, save_model
from detection.observer import JointFriction, ModelMismatch, MomentumObserver
from detection.spectrum import SpectrumDetector
from detection.torque_window import TorqueWindowClassifier, window_features
from detection.wrapper import DetectionWrapper

__all__ = [
    "CLASSES",
    "FUZZY_OBS_KEYS",
    "NO_COLLISION",
    "ARDetector",
    "Architecture",
    "BPNetwork",
    "BPNetworkError",
    "ContactDetector",
    "ContactEventSettings",
    "ContactEvents",
    "DatasetError",
    "DecisionSettings",
    "Detection",
    "DetectionWrapper",
    "Detector",
    "EvidenceRule",
    "Experiment",
    "ExperimentInfo",
    "ExternallyDependentAR",
    "FusedClassifier",
    "FusedModel",
    "FusedSettings",
    "FuzzyDetector",
    "GravityCompensation",
    "ImpactDataset",
    "JointFriction",
    "LMSettings",
    "ModalDetector",
    "ModalEstimate",
    "ModalModels",
    "ModalSettings",
    "ModelError",
    "ModelMismatch",
    "MomentumObserver",
    "OrderSelection",
    "SlidingSpectrum",
    "SpectrumDetector",
    "SpectrumEvidence",
    "SpectrumModel",
    "SpectrumSettings",
    "TakagiSugeno",
    "TorqueWindowClassifier",
    "Windows",
    "amplitude_spectra",
    "decimate",
    "default_detector",
    "estimate_modes",
    "grid_premises",
    "load_fused_model",
    "load_model",
    "save_fused_model",
    "save_model",
    "select_order",
    "sliding_windows",
    "train_network",
    "window_features",
    "window_spectra",
]
