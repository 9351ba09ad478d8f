"""3DETR-, CDPN- and DETR3D-style baselines on NeRF inputs. Installed as ``nerflocbench.baselines``."""
