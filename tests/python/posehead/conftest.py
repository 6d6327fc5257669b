import pytest

pytest.importorskip("torch")


@pytest.fixture(scope="session")
def flash_records(tmp_path_factory):
    """40 small Flash records (10 scenes x 4) in shards, and the head config that reads them."""
    from diffwam_exec.posehead.config import PoseHeadConfig
    from diffwam_exec.posehead.records import write_shards
    from diffwam_exec.posehead.synthetic_records import SyntheticRecordConfig, SyntheticRecordGenerator

    config = PoseHeadConfig.flash().reduced()
    directory = tmp_path_factory.mktemp("flash-records")
    generator = SyntheticRecordGenerator(SyntheticRecordConfig.for_head(config))
    write_shards(directory, generator.records(scenes=10, records_per_scene=4), records_per_shard=16)
    return directory, config
