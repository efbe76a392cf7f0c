import os
from pathlib import Path

import pytest

os.environ.setdefault('GLOG_minloglevel', '2')  # quieter MediaPipe
os.environ.setdefault('TF_CPP_MIN_LOG_LEVEL', '2')

DEV_IMAGES = Path(__file__).resolve().parents[1].parent / 'shared' / 'dev_images'


@pytest.fixture(scope='session')
def dev_images() -> Path:
    if not (DEV_IMAGES / 'SOURCES.txt').is_file():
        pytest.skip('../shared/dev_images is not present')
    return DEV_IMAGES
