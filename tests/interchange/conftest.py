import pytest

from tests.interchange.label_studio import LabelStudio


@pytest.fixture(scope="session")
def label_studio(tmp_path_factory):
    """One Label Studio server per session; it serves local files from under pytest's temporary folder."""
    data = tmp_path_factory.mktemp("label-studio")
    with LabelStudio(data, tmp_path_factory.getbasetemp()) as server:
        yield server
