# --- viewer / plots / PLY (issue 6): paste into .ci/run before the tests -------------------------
# open3d needs libusb-1.0 even to import; offscreen snapshots render through Mesa's software
# Vulkan driver (llvmpipe), so no GPU and no display are needed.
export DEBIAN_FRONTEND=noninteractive
apt-get update -qq
apt-get install -y -qq --no-install-recommends libusb-1.0-0 libvulkan1 mesa-vulkan-drivers
# optional: xvfb lets tests/test_viewer.py also draw one frame of the interactive window (else that test skips)
apt-get install -y -qq --no-install-recommends xvfb xauth
# rich is a core dependency; open3d is the `viewer` extra, matplotlib the `plots` extra, plyfile is in `dev`
python -m pip install -q -e ".[viewer,plots,dev]"
python -c "import open3d, matplotlib, rich, plyfile; print('open3d', open3d.__version__)"
# ---------------------------------------------------------------------------------------------------
